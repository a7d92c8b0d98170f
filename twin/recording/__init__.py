"""Recording the loop to MCAP: one runner sink that writes every tick, and a reader that also
reads a file whose writer was killed.

``Recorder(path)`` is a :class:`~twin.runner.Snapshot` sink. Every tick it writes the tactile
frames, the gripper and arm state, the contact metrics, the estimate (with its histogram), the
gripper command, the controller's state and, on the twin, the ground truth, each on its own
channel with a declared JSON schema (message encoding ``json``, schema encoding
``jsonschema``: what Foxglove reads without plug-ins). Log and publish times are the run's time
in ns (``Snapshot.time_s``); each message also carries ``tick`` and ``wall_s``. The channels and
schemas are listed in :data:`SCHEMAS` and in docs/recording.md.

The package: :mod:`.schema` (the channels' JSON schemas, those of dataclass messages derived
from the dataclasses), :mod:`.codec` (arrays and frames to JSON and back), :mod:`.writer` (the
:class:`Recorder` sink) and :mod:`.reader` (:func:`read_recording`, :func:`iter_messages`).

The tactile arrays (``3D_Positions`` ... ``3D_ResultantMoment``, float64) are stored as
base64 of their little-endian bytes with ``shape`` and ``dtype`` beside them, so a replay
returns them bit for bit and a 400 x 3 array costs 12.8 kB (and 10 us) instead of 15-29 kB
(and 0.7 ms) of decimal text; the resultant force and moment are also written as plain numbers for plotting.

Durability: the recorder cuts a chunk (compressed, CRC'd) at a tick boundary once
``chunk_size`` bytes are pending or ``flush_interval_s`` of wall time has passed, and flushes
the file; a process killed mid-run leaves a file that :func:`iter_messages` reads up to the
last complete chunk (whole ticks only). An unwritable path or too little free space is a
:class:`RecordingError` at construction; a write that fails mid-run (disk full) is counted and
logged, recording stops, and the control loop goes on.
"""

from twin.recording.codec import RecordingError, decode_array, decode_frame, encode_array
from twin.recording.reader import Recording, iter_messages, read_recording
from twin.recording.schema import SCHEMAS, TACTILE_TOPICS, tactile_topic
from twin.recording.writer import Recorder

__all__ = [
    "SCHEMAS",
    "TACTILE_TOPICS",
    "Recorder",
    "Recording",
    "RecordingError",
    "decode_array",
    "decode_frame",
    "encode_array",
    "iter_messages",
    "read_recording",
    "tactile_topic",
]
