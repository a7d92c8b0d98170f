"""Open a recording and the live Foxglove stream in Lichtblick (the open-source fork of Foxglove Studio),
built from its sources, in headless Chromium with docs/foxglove_layout.json, and check what the page renders.

    python scripts/viewer_check.py --source ~/src/lichtblick [--out docs/img] [--json result.json]

``--source`` is a clone of https://github.com/lichtblick-suite/lichtblick. The first run builds its web app
(Yarn 4 through corepack, every package from registry.npmjs.org; Electron's binary is not fetched) into
``~/.cache/gentle-grasp/lichtblick-<commit>``: about 2-3 GB and tens of minutes on 2 cores, so this runs on
demand, not in CI; later runs reuse the build. Then, with the app served on loopback:

1. a 6 s ``cup_watering`` recording on the twin, served over HTTP with Range requests, opened with
   ``?ds=remote-file&ds.url=...``;
2. a ``shake`` run at real time with ``--foxglove PORT`` (its first hold a minute long), opened with
   ``?ds=foxglove-websocket&ds.url=...``.

For each: the layout's panels are on the page, the data source's topics include the layout's, no panel shows
its error boundary and no alert is raised (a warning included), both 3D panels' canvases are not blank
(their pixels vary), and a screenshot goes to ``--out``. Prints one line per check; the last line is JSON;
exit 1 if a check fails.
Needs Debian's chromium and Python playwright (the dev extra); node >= 20 with corepack.
"""

from __future__ import annotations

import argparse
import contextlib
import fnmatch
import http.server
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
LAYOUT = ROOT / "docs" / "foxglove_layout.json"
PLACEHOLDER = "/*LICHTBLICK_SUITE_DEFAULT_LAYOUT_PLACEHOLDER*/"
NPM = "https://registry.npmjs.org"
BUILD_ENV = {
    "COREPACK_NPM_REGISTRY": NPM,
    "COREPACK_ENABLE_DOWNLOAD_PROMPT": "0",
    "YARN_NPM_REGISTRY_SERVER": NPM,
    "YARN_ENABLE_TELEMETRY": "0",
    "YARN_ENABLE_GLOBAL_CACHE": "0",
    "ELECTRON_SKIP_BINARY_DOWNLOAD": "1",
    "PLAYWRIGHT_SKIP_BROWSER_DOWNLOAD": "1",
    "HUSKY": "0",
    "CI": "1",
}


def log(msg: str) -> None:
    print(f"viewer_check: {msg}", flush=True)


def _git(source: Path, *args: str) -> str:
    return subprocess.run(
        ["git", "-C", str(source), *args], check=True, capture_output=True, text=True
    ).stdout


def export(source: Path, rev: str, dest: Path, exclude: list[str]) -> None:
    """The files of ``source``'s ``rev`` (a clone, bare or not) into ``dest``, but those matching
    ``exclude``."""
    listing = subprocess.run(["git", "-C", str(source), "ls-tree", "-r", "-z", rev], check=True,
                             capture_output=True).stdout.split(b"\0")  # fmt: skip
    entries = []
    for line in filter(None, listing):
        meta, name = line.split(b"\t", 1)
        mode, kind, sha = meta.split()
        path = name.decode()
        if kind == b"blob" and not any(fnmatch.fnmatch(path, p) for p in exclude):
            entries.append((mode, sha, path))
    cat = subprocess.Popen(["git", "-C", str(source), "cat-file", "--batch"], stdin=subprocess.PIPE,
                           stdout=subprocess.PIPE)  # fmt: skip
    assert cat.stdin is not None and cat.stdout is not None
    for mode, sha, path in entries:
        cat.stdin.write(sha + b"\n")
        cat.stdin.flush()
        header = cat.stdout.readline().split()
        if header[-1] == b"missing":
            raise SystemExit(f"viewer_check: {path} is missing from {source} (leave it out with --exclude)")
        data = cat.stdout.read(int(header[2]))
        cat.stdout.read(1)  # the newline after each object
        out = dest / path
        out.parent.mkdir(parents=True, exist_ok=True)
        if mode == b"120000":
            out.symlink_to(data.decode())
        else:
            out.write_bytes(data)
            if mode == b"100755":
                out.chmod(0o755)
    cat.stdin.close()
    cat.wait()


def build(source: Path, rev: str, cache: Path, exclude: list[str], resolutions: list[str]) -> Path:
    """The built web app (a directory with index.html) of ``source`` at ``rev``, built once into ``cache``;
    ``resolutions`` (NAME@VERSION) pin packages whose locked version the registry lacks."""
    commit = _git(source, "rev-parse", rev).strip()
    work = cache / f"lichtblick-{commit[:12]}"
    app = work / "web" / ".webpack"
    if (app / "index.html").is_file():
        log(f"using the build of {commit[:12]} in {work}")
        return app
    if not (work / "package.json").is_file():
        work.mkdir(parents=True, exist_ok=True)
        log(f"exporting {source} at {commit[:12]} to {work}")
        export(source, commit, work, exclude)
        if resolutions:
            pkg = json.loads((work / "package.json").read_text())
            for r in resolutions:
                name, _, version = r.rpartition("@")
                pkg.setdefault("resolutions", {})[name] = version
            (work / "package.json").write_text(json.dumps(pkg, indent=2) + "\n")
    env = {**os.environ, **BUILD_ENV, "YARN_ENABLE_IMMUTABLE_INSTALLS": "0" if resolutions else "1"}
    install = ["corepack", "yarn", "install"] + ([] if resolutions else ["--immutable"])
    for step in (install, ["corepack", "yarn", "web:build:prod"]):
        log(f"{' '.join(step)} in {work} (this takes a while)")
        t0 = time.monotonic()
        with open(work / "build.log", "ab") as out:
            rc = subprocess.run(step, cwd=work, env=env, stdout=out, stderr=subprocess.STDOUT).returncode
        if rc != 0:
            raise SystemExit(f"viewer_check: {' '.join(step)} failed (exit {rc}); see {work / 'build.log'}")
        log(f"  done in {time.monotonic() - t0:.0f} s")
    return app


class _RangeHandler(http.server.SimpleHTTPRequestHandler):
    """Static files with single-range requests (the remote-file source reads MCAP by ranges)."""

    def log_message(self, format: str, *args: Any) -> None:  # quiet
        pass

    def end_headers(self) -> None:
        self.send_header("Accept-Ranges", "bytes")
        self.send_header("Access-Control-Allow-Origin", "*")
        self.send_header("Access-Control-Expose-Headers", "Accept-Ranges, Content-Length, Content-Range")
        super().end_headers()

    def do_GET(self) -> None:
        rng = self.headers.get("Range")
        path = Path(self.translate_path(self.path))
        if rng is None or not path.is_file() or not rng.startswith("bytes="):
            return super().do_GET()
        size = path.stat().st_size
        first, _, last = rng[6:].partition("-")
        start = int(first) if first else max(0, size - int(last))
        end = min(size - 1, int(last)) if first and last else size - 1
        if start > end or start >= size:
            self.send_response(416)
            self.send_header("Content-Range", f"bytes */{size}")
            self.end_headers()
            return
        self.send_response(206)
        self.send_header("Content-Type", "application/octet-stream")
        self.send_header("Content-Range", f"bytes {start}-{end}/{size}")
        self.send_header("Content-Length", str(end - start + 1))
        self.end_headers()
        with open(path, "rb") as f:
            f.seek(start)
            self.wfile.write(f.read(end - start + 1))


@contextlib.contextmanager
def serve(directory: Path) -> Iterator[int]:
    handler = lambda *a, **k: _RangeHandler(*a, directory=str(directory), **k)  # noqa: E731
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield int(server.server_address[1])
    finally:
        server.shutdown()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def stage(app: Path, site: Path) -> None:
    """The app with docs/foxglove_layout.json as its default layout (used by a profile without layouts)."""
    shutil.copytree(app, site)
    index = site / "index.html"
    html = index.read_text()
    if PLACEHOLDER not in html:
        raise SystemExit("viewer_check: the build's index.html has no default-layout placeholder")
    index.write_text(html.replace(PLACEHOLDER, LAYOUT.read_text().strip()))


_PAGE_STATE = """() => {
  const panels = [...document.querySelectorAll('[data-testid^="panel-mouseenter-container"]')]
    .map((e) => e.getAttribute('data-testid').split(' ')[1]);
  const text = document.body.innerText;
  const canvases = [...document.querySelectorAll('[data-testid^="panel-mouseenter-container 3D"] canvas')]
    .map((c) => ({w: c.width, h: c.height}));
  return {panels, panelErrors: (text.match(/This panel encountered an unexpected error/g) || []).length,
          text: text.slice(0, 20000), canvases};
}"""


def _alerts(sidebar_text: str) -> list[str]:
    """The alerts Lichtblick's alerts sidebar lists (its text after the tab names)."""
    if not sidebar_text:
        return ["(the alerts sidebar could not be read)"]
    body = sidebar_text.split("Layouts", 1)[-1].strip()
    return [] if body == "No alerts found" else [line for line in body.splitlines() if line.strip()][:20]


def _canvas_drawn(page: Any, panel: str, out: Path) -> float:
    """The share of a 3D panel's pixels that differ from its background (its most common grey) by more
    than 40 levels: 0 for an empty scene, whose grid alone stays within that."""
    import numpy as np
    from PIL import Image

    el = page.locator(f'[data-testid="panel-mouseenter-container {panel}"] canvas').first
    el.screenshot(path=str(out))
    px = np.asarray(Image.open(out).convert("L"), dtype=np.int16)
    background = int(np.bincount(px.ravel()).argmax())
    return float(np.mean(np.abs(px - background) > 40))


def _settings_text(page: Any, panel: str) -> str:
    """The panel's settings tree as the left sidebar shows it (where a 3D panel reports its layers' and
    topics' errors)."""
    with contextlib.suppress(Exception):
        page.get_by_test_id("panel-settings-left").click(timeout=3000)
    with contextlib.suppress(Exception):
        page.locator(f'[data-testid="panel-mouseenter-container {panel}"]').click(position={"x": 60, "y": 8},
                                                                                 timeout=5000)  # fmt: skip
        time.sleep(1.0)
        return str(page.locator('[data-testid="sidebar-left"]').inner_text(timeout=5000))
    return ""


def check_page(page: Any, url: str, name: str, out_dir: Path, wait_s: float) -> dict[str, Any]:
    layout = json.loads(LAYOUT.read_text())
    want_panels = sorted(layout["configById"])
    page.goto(url)
    deadline = time.monotonic() + 120
    state: dict[str, Any] = {}
    while time.monotonic() < deadline:
        state = page.evaluate(_PAGE_STATE)
        if sorted(state["panels"]) == want_panels:
            break
        time.sleep(1.0)
    time.sleep(wait_s)  # let data arrive and the panels draw
    state = page.evaluate(_PAGE_STATE)
    shot = out_dir / f"lichtblick_{name}.png"
    page.screenshot(path=str(shot))
    # the topics the data source offers, from the left sidebar's Topics tab
    topics_text = ""
    with contextlib.suppress(Exception):
        page.get_by_test_id("topics-left").click(timeout=5000)
        time.sleep(1.0)
        topics_text = page.locator('[data-testid="sidebar-left"]').inner_text(timeout=5000)
    with contextlib.suppress(Exception):
        page.get_by_test_id("alerts-left").click(timeout=5000)
        time.sleep(1.0)
    alerts_text = ""
    with contextlib.suppress(Exception):
        alerts_text = page.locator('[data-testid="sidebar-left"]').inner_text(timeout=5000)
    page.screenshot(path=str(out_dir / f"lichtblick_{name}_alerts.png"))
    drawn = {p: _canvas_drawn(page, p, out_dir / f"lichtblick_{name}_{p.replace('!', '_')}.png")
             for p in want_panels if p.startswith("3D")}  # fmt: skip
    settings = {p: _settings_text(page, p) for p in drawn}
    needed = ["/tactile/left/field", "/tactile/right/field", "/tf", "/estimate", "/controller"]
    result = {
        "url": url,
        "panels": sorted(state["panels"]),
        "panels_ok": sorted(state["panels"]) == want_panels,
        "panel_errors": state["panelErrors"],
        "topics_seen": [t for t in needed if t in topics_text],
        "alerts_text": alerts_text[:2000],
        # every alert counts, a warning too ("High frequency topics detected"): the sidebar's text after
        # its tab names is "No alerts found" or the alerts
        "alerts": _alerts(alerts_text),
        "canvas_drawn": drawn,
        "settings_text": {p: t[:1500] for p, t in settings.items()},
        "settings_errors": {p: [line for line in t.splitlines() if "rror" in line or "issing" in line][:10]
                            for p, t in settings.items()},
        "screenshot": str(shot),
    }
    result["ok"] = (result["panels_ok"] and result["panel_errors"] == 0 and not result["alerts"]
                    and len(result["topics_seen"]) == len(needed)
                    and all(v > 0.002 for v in drawn.values())
                    and not any(result["settings_errors"].values()))  # fmt: skip
    log(f"{name}: panels {'ok' if result['panels_ok'] else state['panels']}, "
        f"panel errors {result['panel_errors']}, alerts {len(result['alerts'])}, "
        f"topics {len(result['topics_seen'])}/{len(needed)}, 3D panels drawn {drawn}, "
        f"settings errors {result['settings_errors']}: "
        f"{'ok' if result['ok'] else 'FAILED'}")  # fmt: skip
    return result


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--source", type=Path, required=True, help="a clone of lichtblick-suite/lichtblick")
    cache = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "gentle-grasp"
    ap.add_argument("--cache", type=Path, default=cache)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "img")
    ap.add_argument("--commit", default="HEAD", help="the source's commit to build (default HEAD)")
    ap.add_argument("--resolution", action="append", default=[], metavar="NAME@VERSION",
                    help="pin a package whose locked version the registry lacks (the lock file then changes)")
    ap.add_argument("--exclude", action="append", default=[], metavar="PATTERN",
                    help="leave these paths of the source out (e.g. test fixtures a partial clone lacks)")
    ap.add_argument("--json", type=Path, default=None, help="also write the result here")
    ap.add_argument("--chromium", default=shutil.which("chromium") or "/usr/bin/chromium")
    args = ap.parse_args()
    source = args.source.expanduser()
    app = build(source, args.commit, args.cache.expanduser(), args.exclude, args.resolution)
    args.out.mkdir(parents=True, exist_ok=True)
    from playwright.sync_api import sync_playwright

    results: dict[str, Any] = {"lichtblick_commit": _git(source, "rev-parse", args.commit).strip(),
                               "lichtblick_resolutions": args.resolution,
                               "project_commit": _git(ROOT, "rev-parse", "HEAD").strip()}  # fmt: skip
    with tempfile.TemporaryDirectory(prefix="viewer_check_") as tmp:
        site = Path(tmp) / "site"
        stage(app, site)
        rec = site / "run.mcap"
        log("recording 6 s of cup_watering on the twin")
        subprocess.run([sys.executable, "-m", "twin", "run", "--scenario", "cup_watering", "--duration", "6",
                        "--record", str(rec), "-q"],
                       check=True, cwd=ROOT, stdout=subprocess.DEVNULL)  # fmt: skip
        with serve(site) as port, sync_playwright() as pw:
            flags = ["--no-sandbox", "--headless=new", "--use-angle=swiftshader",
                     "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist"]  # fmt: skip
            browser = pw.chromium.launch(executable_path=args.chromium, args=flags)
            try:
                base = f"http://127.0.0.1:{port}/"
                ctx = browser.new_context(viewport={"width": 1600, "height": 1000})
                url = f"{base}?ds=remote-file&ds.url={base}run.mcap"
                results["recording"] = check_page(ctx.new_page(), url, "recording", args.out, wait_s=8.0)
                ctx.close()
                ws = _free_port()
                log(f"a shake run at real time, served live on ws://127.0.0.1:{ws}")
                # the hold before the shakes lasts a minute: the stream is on while the page loads and draws
                cmd = [sys.executable, "-m", "twin", "run", "--scenario", "shake", "--realtime", "--foxglove",
                       str(ws), "--set", "steps.3.duration_s=60", "--duration", "120", "-q"]  # fmt: skip
                live = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL)
                try:
                    time.sleep(6.0)
                    ctx = browser.new_context(viewport={"width": 1600, "height": 1000})
                    url = f"{base}?ds=foxglove-websocket&ds.url=ws://127.0.0.1:{ws}"
                    results["live"] = check_page(ctx.new_page(), url, "live", args.out, wait_s=6.0)
                    ctx.close()
                finally:
                    live.terminate()
                    with contextlib.suppress(subprocess.TimeoutExpired):
                        live.wait(timeout=20)
                    live.kill()
            finally:
                browser.close()
    results["ok"] = all(results[k]["ok"] for k in ("recording", "live"))
    results["date"] = time.strftime("%Y-%m-%d")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    print(json.dumps(results))
    return 0 if results["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
