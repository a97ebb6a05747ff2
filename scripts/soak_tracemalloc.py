"""Where does the server's memory go over a soak? ``python scripts/soak_tracemalloc.py [--seconds 600] [--out FILE]``.

The memory soak of ``benchmarks/bench_server.py`` watches the server's resident memory
(RSS), which cannot tell Python objects that pile up (a leak in our code) from the C
library's allocator holding on to freed memory. This runs the same mixed load (two
clients predicting back to back, a 30 frames/s WebSocket stream, a 10 s video job every
minute) against a server started under ``tracemalloc``, which snapshots every Python
allocation once a minute, and reports the traced Python heap over the soak and the source
lines whose allocations changed most (grew or shrank) from the first snapshot after the
server was ready to the last. A flat traced heap under a creeping RSS puts the creep outside Python objects.

A diagnostic, not a benchmark: tracemalloc slows the server several-fold (its start-up,
imports traced, takes minutes on 2 cores), so its speed and RSS mean nothing here.
"""

from __future__ import annotations

import argparse
import glob
import os
import socket
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from benchmarks import wait_ready  # noqa: E402
from benchmarks.bench_server import _distinct_windows, _Server, _soak  # noqa: E402

# run in the server process: snapshots every minute (named by the time they were taken), then `mtnet serve`
WRAPPER = """
import gc, os, sys, threading, time, tracemalloc
tracemalloc.start(8)
out = os.environ["SOAK_SNAPSHOTS"]
def snap():
    while True:
        time.sleep(60)
        gc.collect()
        tracemalloc.take_snapshot().dump(os.path.join(out, f"{time.time():.0f}.tm"))
threading.Thread(target=snap, daemon=True).start()
from mtnet.cli import main
main(sys.argv[1:])
"""


class TracedServer(_Server):
    """bench_server's server subprocess (its rss, cpu and stop), started under tracemalloc."""

    def __init__(self, data: Path, snapshots: Path):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            self.port = s.getsockname()[1]
        self.url = f"http://127.0.0.1:{self.port}"
        env = {**os.environ, "PYTHONPATH": str(REPO), "SOAK_SNAPSHOTS": str(snapshots)}
        self.proc = subprocess.Popen([sys.executable, "-c", WRAPPER, "serve", "--port", str(self.port), "--data-dir", str(data),
                                      "--log-level", "warning"], cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
        wait_ready(self.proc, self.url, timeout=900)
        self.ready = time.time()


def analyse(snapshots: Path, ready: float, end: float, top: int = 10) -> str:
    files = sorted((float(Path(f).stem), f) for f in glob.glob(str(snapshots / "*.tm")))
    during = [(t, f) for t, f in files if ready <= t <= end + 5]
    if len(during) < 2:
        return "fewer than 2 snapshots during the soak: run it longer"
    traced = []
    for t, f in during:
        snap = tracemalloc.Snapshot.load(f)
        traced.append(((t - ready) / 60, sum(tr.size for tr in snap.traces) / 2**20))
    m = np.array(traced)
    slope = float(np.polyfit(m[:, 0], m[:, 1], 1)[0]) if len(m) >= 3 else float("nan")
    first, last = tracemalloc.Snapshot.load(during[0][1]), tracemalloc.Snapshot.load(during[-1][1])
    lines = [f"Traced Python heap during the soak (minutes after ready: MiB): {', '.join(f'{a:.1f}: {b:.1f}' for a, b in traced)}",
             f"slope {slope:+.2f} MiB/min; from {m[0, 1]:.1f} to {m[-1, 1]:.1f} MiB", "",
             f"Largest changes by source line, {m[0, 0]:.1f} -> {m[-1, 0]:.1f} min:", ""]  # fmt: skip
    lines += [f"    {st}" for st in last.compare_to(first, "lineno")[:top]]
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=600.0, help="soak length [600]")
    p.add_argument("--out", type=Path, default=None, help="also write the report here")
    a = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        (tmp / "snapshots").mkdir()
        print("starting the server under tracemalloc (minutes: every import is traced) ...", file=sys.stderr)
        server = TracedServer(tmp / "data", tmp / "snapshots")
        try:
            print(f"soaking for {a.seconds:.0f} s ...", file=sys.stderr)
            # as the benchmark's soak: never the same window twice in a row, more frames than the feature cache holds
            windows = _distinct_windows(1000, 5, 120, 160)
            soak = _soak(server, windows, windows[0][0][1][1], a.seconds, tmp)
            end = time.time()
            time.sleep(65)  # one more snapshot after the load stops
        finally:
            server.stop()
        report = analyse(tmp / "snapshots", server.ready, end + 65)
        report = (f"Load: {soak['counts']}\nRSS (tracemalloc's own overhead included): {soak['mib'][0]:.0f} -> {soak['mib'][-1]:.0f} MiB\n\n"
                  + report)  # fmt: skip
    print(report)
    if a.out:
        a.out.write_text(report + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
