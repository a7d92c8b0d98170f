// Reads an MCAP file with the TypeScript reference reader (@mcap/core) the way a Foxglove-compatible
// viewer does (the indexed reader, zstd chunks), decodes every message by its channel's encoding
// (protobuf from the schema's FileDescriptorSet with protobufjs, JSON), and prints per topic the
// message count and what the first message holds, as one JSON line.
//
// Usage: node read_mcap.mjs FILE.mcap
import { open } from "node:fs/promises";
import { McapIndexedReader } from "@mcap/core";
import { decompress } from "fzstd";
import protobuf from "protobufjs";
import "protobufjs/ext/descriptor.js";

const path = process.argv[2];
const fh = await open(path, "r");
const readable = {
  size: async () => BigInt((await fh.stat()).size),
  read: async (offset, length) => {
    const buf = new Uint8Array(Number(length));
    await fh.read(buf, 0, Number(length), Number(offset));
    return buf;
  },
};
const reader = await McapIndexedReader.Initialize({
  readable,
  decompressHandlers: { zstd: (data, size) => decompress(data, new Uint8Array(Number(size))) },
});
const types = new Map();
function protoType(schema) {
  let t = types.get(schema.id);
  if (!t) {
    const root = protobuf.Root.fromDescriptor(schema.data);
    t = root.lookupType(schema.name);
    types.set(schema.id, t);
  }
  return t;
}
const text = new TextDecoder();
const topics = {};
let messages = 0;
for await (const m of reader.readMessages()) {
  const channel = reader.channelsById.get(m.channelId);
  const schema = reader.schemasById.get(channel.schemaId);
  let body;
  if (channel.messageEncoding === "protobuf") {
    body = protoType(schema).toObject(protoType(schema).decode(m.data), { longs: Number, bytes: Array });
  } else if (channel.messageEncoding === "json") {
    body = JSON.parse(text.decode(m.data));
  } else {
    throw new Error(`unknown message encoding ${channel.messageEncoding} on ${channel.topic}`);
  }
  messages += 1;
  const entry = (topics[channel.topic] ??= {
    count: 0, schema: schema?.name ?? "", encoding: channel.messageEncoding, first: null,
  });
  entry.count += 1;
  if (entry.first === null) {
    const first = {};
    for (const [k, v] of Object.entries(body)) {
      if (Array.isArray(v)) first[k] = { length: v.length };
      else if (v !== null && typeof v === "object") first[k] = "object";
      else first[k] = v;
    }
    if (Array.isArray(body.arrays)) {
      first.arrays = body.arrays.map((a) => ({
        name: a.name, shape: a.shape, codes: (a.codes ?? []).length, data: (a.data ?? []).length,
        unchanged: Boolean(a.unchanged),
      }));
    }
    entry.first = first;
  }
}
const stats = reader.statistics;
console.log(JSON.stringify({
  messages,
  statistics_messages: stats ? Number(stats.messageCount) : null,
  channels: reader.channelsById.size,
  topics,
}));
await fh.close();
