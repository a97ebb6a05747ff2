"""Mirror Touch benchmarks: ``python -m benchmarks [generate|render|loader|train|model|server|viewer|all]``.

Each benchmark returns a :class:`Result` (a titled table plus notes); the
runner prints it and writes it into ``docs/benchmarks.md``, replacing that
benchmark's previous section and keeping the others. Figures are always
measured by the run that writes them.
"""

from __future__ import annotations

import os
import platform
import re
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
DOC = REPO / "docs" / "benchmarks.md"


@dataclass
class Result:
    key: str  # section id in docs/benchmarks.md: "generate", "loader"
    title: str
    header: list[str]
    rows: list[list[str]]
    notes: list[str] = field(default_factory=list)
    machine: dict = field(default_factory=dict)
    date: str = ""

    def markdown(self) -> str:
        lines = [f"## {self.title}", ""]
        m = self.machine
        lines.append(f"Run {self.date} on {m.get('cores')} cores ({m.get('cpu')}), {m.get('memory')}, Python {m.get('python')}, torch {m.get('torch')}; load average before/after: {m.get('load_before')} / {m.get('load_after', '?')}.")
        lines.append("")
        lines.append("| " + " | ".join(self.header) + " |")
        lines.append("| " + " | ".join("---" for _ in self.header) + " |")
        for row in self.rows:
            lines.append("| " + " | ".join(row) + " |")
        if self.notes:
            lines.append("")
            lines += [f"- {n}" for n in self.notes]
        return "\n".join(lines) + "\n"


# ------------------------------------------------------------------ machine
def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown CPU"


def cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def memory() -> str:
    try:
        text = Path("/proc/meminfo").read_text()
        kb = int(re.search(r"MemTotal:\s+(\d+)", text).group(1))
        return f"{kb / 2**20:.0f} GiB RAM"
    except (OSError, AttributeError):
        return "RAM unknown"


def load() -> str:
    try:
        return "{:.2f}".format(os.getloadavg()[0])
    except OSError:
        return "?"


def machine() -> dict:
    import torch

    return {
        "cores": cores(),
        "cpu": cpu_model(),
        "memory": memory(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "load_before": load(),
    }


def exit_on_sigterm() -> None:
    """Make SIGTERM (a plain ``kill``) exit through Python, so each benchmark's ``finally``
    stops the servers it started and removes its temporary directories."""
    import signal

    signal.signal(signal.SIGTERM, lambda *_: sys.exit(128 + signal.SIGTERM))


def clean_env() -> dict:
    """This process's environment without its ``MTNET_*`` settings, for a server a benchmark
    starts: its figures are labelled as those of the defaults (or of the settings it passes)."""
    return {k: v for k, v in os.environ.items() if not k.startswith("MTNET_")}


def wait_ready(proc, url: str, timeout: float = 300.0) -> None:
    """Wait until the server subprocess ``proc`` at ``url`` answers ``/v1/ready``; one that
    never does (or a stop meanwhile) is terminated, not left running."""
    import httpx

    try:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if proc.poll() is not None:
                raise RuntimeError(f"the server exited with {proc.returncode}")
            try:
                if httpx.get(url + "/v1/ready", timeout=2).status_code == 200:
                    return
            except httpx.TransportError:
                pass
            time.sleep(0.2)
        raise RuntimeError("the server did not become ready")
    except BaseException:
        proc.terminate()
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
        raise


def bench_dataset(data: str | None, episodes: int, tmp: Path, tag: str, seed: int = 0) -> tuple[Path, float | None]:
    """``data``, or (without it) ``episodes`` VT episodes generated into
    ``tmp`` first; returns the dataset and the generation time (not part of
    any figure), None when it was given."""
    if data is not None:
        return Path(data), None
    from mtnet.data.generate import GenerateConfig, generate

    root = tmp / "dataset"
    print(f"[{tag}] generating {episodes} VT episodes into {root} (not timed) ...", file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    generate(root, GenerateConfig(episodes=episodes, hand_sequences=0, seed=seed), workers=cores(), progress=sys.stderr.isatty())
    return root, time.perf_counter() - t0


def now() -> str:
    return time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())


# ------------------------------------------------------------------ statistics and formatting
def median(values) -> float:
    return float(statistics.median(values))


def spread(values, fmt: str = "{:.2f}") -> str:
    """``median (min-max, n runs)``."""
    values = list(values)
    if len(values) == 1:
        return f"{fmt.format(values[0])} (1 run)"
    return f"{fmt.format(median(values))} ({fmt.format(min(values))}-{fmt.format(max(values))}, {len(values)} runs)"


def human_bytes(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} GiB"


def seconds(s: float) -> str:
    return f"{s:.1f} s ({s / 60:.1f} min)" if s >= 60 else f"{s:.2f} s"


def dir_size(root: Path) -> int:
    total = 0
    for dirpath, _, names in os.walk(root):
        for name in names:
            try:
                total += os.path.getsize(os.path.join(dirpath, name))
            except OSError:
                pass
    return total


# ------------------------------------------------------------------ the document
DOC_HEAD = """# Benchmarks

Measured by `python -m benchmarks [generate|render|loader|train|model|server|viewer|all]` (or `make bench`);
every section below is rewritten by the run that measured it, with its date,
machine and the load average around it (other work on the machine slows the
figures down). Figures are medians over repeated runs, with the range.
How to run and what each benchmark measures: `benchmarks/README.md`.
"""

SECTION = re.compile(r"<!-- bench:([\w-]+) -->\n.*?<!-- /bench:\1 -->\n", re.S)


def write_doc(results: list[Result], path: Path = DOC) -> Path:
    """Replace (or add) each result's section; keep the other sections."""
    sections: dict[str, str] = {}
    if path.exists():
        for m in SECTION.finditer(path.read_text()):
            sections[m.group(1)] = m.group(0)
    for r in results:
        sections[r.key] = f"<!-- bench:{r.key} -->\n{r.markdown()}<!-- /bench:{r.key} -->\n"
    order = ["generate", "generate-quick", "render", "loader", "train"]
    keys = [k for k in order if k in sections] + sorted(k for k in sections if k not in order)
    text = DOC_HEAD + "".join("\n" + sections[k] for k in keys)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
    return path
