"""``python -m benchmarks [generate|render|loader|train|model|server|viewer|all] [options]``: run, print, write docs/benchmarks.md."""

from __future__ import annotations

import argparse
import sys

from benchmarks import DOC, exit_on_sigterm, write_doc


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks", description="Mirror Touch benchmarks; results are printed and written to docs/benchmarks.md.")
    p.add_argument("which", nargs="?", default="all", choices=["generate", "render", "loader", "train", "model", "server", "viewer", "all"])
    p.add_argument("--quick", action="store_true", help="generate: a tenth of the default episodes and sequences (200 + 10 instead of 2,000 + 100), and extrapolate the full time; server: a tiny model and a 20 s soak; viewer: fewer viewers and seconds")
    p.add_argument("--repeats", type=int, default=None, help="repeats per measurement (generate: 1 full / 3 quick; loader: 5; train: 15 steps; model: 200 calls; server: 3 video jobs); render and viewer take none")
    p.add_argument("--workers", type=int, default=None, help="generate: worker processes (default: all cores)")
    p.add_argument("--keep", metavar="DIR", default=None, help="generate: keep the (last) generated dataset in DIR, e.g. for `loader --data DIR`")
    p.add_argument("--data", metavar="DIR", default=None, help="loader, train: use this dataset instead of generating one; model: score fast inference against eager on it and time the shipped step's epoch")
    p.add_argument("--episodes", type=int, default=100, help="loader, train: episodes to generate when --data is not given (default 100)")
    p.add_argument("--checkpoint", metavar="RUN", default=None, help="model, server: the checkpoint to time (default: the shipped demo model)")
    p.add_argument("--soak", type=float, default=None, help="server: seconds of the memory soak, 0 for none (default 600; 20 with --quick)")
    p.add_argument("--no-write", action="store_true", help=f"print only; do not update {DOC.relative_to(DOC.parent.parent)}")
    args = p.parse_args(argv)
    exit_on_sigterm()

    results = []
    if args.which in ("generate", "all"):
        from benchmarks import bench_generate

        results.append(bench_generate.run(quick=args.quick, repeats=args.repeats, workers=args.workers, keep=args.keep))
        print(results[-1].markdown(), flush=True)
        if not args.no_write:
            write_doc(results[-1:])
    if args.which in ("render", "all"):
        from benchmarks import bench_render

        results.append(bench_render.run())
        print(results[-1].markdown(), flush=True)
        if not args.no_write:
            write_doc(results[-1:])
    if args.which in ("loader", "all"):
        from benchmarks import bench_loader

        data = args.data
        if data is None and args.which == "all" and args.keep:
            data = args.keep  # measure the loader on the dataset just generated
        results.append(bench_loader.run(data=data, episodes=args.episodes, repeats=args.repeats or 5))
        print(results[-1].markdown(), flush=True)
        if not args.no_write:
            write_doc(results[-1:])
    if args.which in ("train", "all"):
        from benchmarks import bench_train

        results.append(bench_train.run(data=args.data or args.keep, episodes=args.episodes, repeats=args.repeats or 15))
        print(results[-1].markdown(), flush=True)
        if not args.no_write:
            write_doc(results[-1:])
    if args.which in ("model", "all"):
        from benchmarks import bench_model

        results.append(bench_model.run(checkpoint=args.checkpoint, repeats=args.repeats or 200, data=args.data or args.keep))
        print(results[-1].markdown(), flush=True)
        if not args.no_write:
            write_doc(results[-1:])
    if args.which in ("server", "all"):
        from benchmarks import bench_server

        results.append(bench_server.run_cli(checkpoint=args.checkpoint, quick=args.quick, soak=args.soak, repeats=args.repeats or 3, write=not args.no_write))
        print(results[-1].markdown(), flush=True)
        if not args.no_write:
            write_doc(results[-1:])
    if args.which in ("viewer", "all"):
        from benchmarks import bench_viewer

        results.append(bench_viewer.run(quick=args.quick))
        print(results[-1].markdown(), flush=True)
        if not args.no_write:
            write_doc(results[-1:])
    if not args.no_write:
        print(f"written to {DOC}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
