"""The `shiftstack` command line: render, denoise, watch, view, batch, import, info, bench,
eval.

Exit status: 0 on success, 2 on bad usage or bad input (one line on stderr), 1 on an
internal error. A failed command leaves earlier outputs intact (every write is atomic and
happens only after all the work succeeded).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

__all__ = ["main", "build_parser"]

EXIT_OK, EXIT_INTERNAL, EXIT_USAGE = 0, 1, 2


class UsageError(Exception):
    """Bad command-line input found after argument parsing."""


def _int_at_least(lo: int):
    """An argparse type: an integer >= lo."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"expected an integer >= {lo}, got {v}")
        return v

    return parse


_positive_int = _int_at_least(1)
_nonneg_int = _int_at_least(0)


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (v > 0 and v < float("inf")):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text}")
    return v


def _add_filter_args(p: argparse.ArgumentParser) -> None:
    from .denoise import CLI_MODE, COLOR_SPACES, DEFAULTS, MODES, TONEMAPS

    g = p.add_argument_group("filter parameters (defaults: the paper's, but --mode)")
    g.add_argument("--mode", choices=MODES, default=CLI_MODE,
                   help="adaptive: beyond the paper, noise-aware non-local means on the "
                        "albedo-demodulated average, filter chosen per pixel; shift: the "
                        "paper's 3D window over the shifted frames; noshift: the paper's 2D "
                        "filter of the frame average with the spread weight "
                        "(default: %(default)s)")
    g.add_argument("--radius", type=_nonneg_int, default=DEFAULTS["radius"],
                   help="window radius r in pixels of shift and noshift (default: %(default)s)")
    g.add_argument("--search-radius", dest="search_radius", type=_nonneg_int,
                   default=DEFAULTS["search_radius"],
                   help="window radius of mode adaptive (default: %(default)s)")
    g.add_argument("--sigma", type=_positive_float, default=None,
                   help="spatial standard deviation in pixels (default: (2r + 1) / 4)")
    for name in ("k_tex", "k_col", "z_max", "n_max", "k_s"):
        g.add_argument(f"--{name.replace('_', '-')}", dest=name, type=_positive_float,
                       default=DEFAULTS[name], help="(default: %(default)s)")
    g.add_argument("--tonemap", choices=TONEMAPS, default=DEFAULTS["tonemap"],
                   help="tone-mapping operator (default: %(default)s)")
    g.add_argument("--exposure", type=_positive_float, default=DEFAULTS["exposure"],
                   help="linear exposure multiplier before tone mapping (default: %(default)s)")
    g.add_argument("--color-space", dest="color_space", choices=COLOR_SPACES,
                   default=DEFAULTS["color_space"],
                   help="values the colour distance is measured on (default: %(default)s)")
    g.add_argument("--threads", type=_nonneg_int, default=0,
                   help="worker threads, 0 = all cores (default: %(default)s)")


def build_parser() -> argparse.ArgumentParser:
    from .mitsuba.scenes import BUILTIN_SCENES
    from .mitsuba.variant import VARIANTS
    from .stack import OFFSET_SEQUENCES

    parser = argparse.ArgumentParser(
        prog="shiftstack",
        description="Render and denoise stacks of sub-pixel-shifted Monte Carlo frames.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    r = sub.add_parser("render", help="render a shifted stack with Mitsuba 3 or Blender Cycles",
                       description="Render K sub-pixel-shifted frames (with depth, normal and "
                                   "albedo) into a stack directory. Finished frames are kept "
                                   "if the render is killed; the same command resumes.")
    r.add_argument("scene", help=f"Mitsuba XML file, built-in scene ({', '.join(BUILTIN_SCENES)}), "
                                 "or Blender .blend file")
    r.add_argument("--frames", "-k", type=_positive_int, default=16,
                   help="frames K (default: %(default)s)")
    r.add_argument("--spp", type=_positive_int, default=4,
                   help="samples per pixel of each frame (default: %(default)s)")
    r.add_argument("--offsets", choices=OFFSET_SEQUENCES, default="hammersley",
                   help="sub-pixel offset sequence (default: %(default)s)")
    r.add_argument("--width", type=_positive_int, default=None,
                   help="image width (default: the scene's); alone, keeps the aspect ratio")
    r.add_argument("--height", type=_positive_int, default=None, help="image height")
    r.add_argument("--out", "-o", required=True, help="stack directory to write")
    r.add_argument("--seed", type=_nonneg_int, default=0, help="base seed (default: 0)")
    r.add_argument("--variant", choices=VARIANTS, default="auto",
                   help="Mitsuba variant; auto picks llvm_ad_rgb where LLVM 19+ is found "
                        "(default: %(default)s)")
    r.add_argument("--renderer", choices=("auto", "mitsuba", "cycles"), default="auto",
                   help="auto: Blender Cycles (through bpy) for a .blend file, Mitsuba 3 "
                        "otherwise (default: %(default)s)")
    r.add_argument("--render-threads", type=_positive_int, default=None,
                   help="renderer threads per process (default: all cores); 1 makes frames "
                        "bitwise reproducible")
    r.add_argument("--reference-spp", type=_positive_int, default=None,
                   help="also render reference.exr with this many samples in total, spread "
                        "over the same offsets")
    _add_cluster_args(r, "frames and reference passes")
    r.add_argument("--preview", action="store_true",
                   help="after each frame, update OUT/preview/ (average and filtered image "
                        "so far, progress.json with metrics against a reference)")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")

    d = sub.add_parser("denoise", help="denoise a stack directory",
                       description="Filter a stack with the paper's method and write the "
                                   "HDR result as EXR (and optionally PNG). The frames are "
                                   "read and the outputs written in strips of rows, so "
                                   "memory is bounded by the strip, not the image.")
    d.add_argument("stack", help="stack directory (or its stack.json)")
    d.add_argument("--out", "-o", required=True, help="output EXR (linear HDR, R G B)")
    d.add_argument("--png", default=None, help="also write the tone-mapped result as PNG")
    d.add_argument("--noisy-png", default=None,
                   help="also write the plain average of the frames (tone-mapped) as PNG")
    d.add_argument("--frames-out", default=None,
                   help="also write the filtered frames F_k as EXRs into this folder")
    _add_cluster_args(d, "strips")
    d.add_argument("--tile-rows", type=_positive_int, default=None,
                   help="rows per strip read and filtered at a time (rounded up to a multiple "
                        "of 32); memory grows with it (default: 32 per worker thread)")
    d.add_argument("--no-progress", action="store_true", help="no progress bar")
    d.add_argument("--ref", default="auto",
                   help="reference EXR to report PSNR and relMSE against; 'auto' uses "
                        "reference.exr of the stack where present, 'none' skips "
                        "(default: %(default)s)")
    _add_filter_args(d)

    b = sub.add_parser("bench", help="time the filter next to Open Image Denoise",
                       description="Time the filter on synthetic stacks (K in 1, 4, 16; r in "
                                   "2, 3, 5) and OIDN on the same image, in one run: each "
                                   "row's ratio is against OIDN timed alternately with it.")
    b.add_argument("--size", type=_positive_int, default=None,
                   help="image side in pixels (default: 1024, i.e. 1 MP)")
    b.add_argument("--quick", action="store_true", help="small images, for a smoke test")
    b.add_argument("--full", action="store_true", help="also the 4096x4096 size-scaling point")
    b.add_argument("--json", default=None, help="also write the results to this JSON file")
    b.add_argument("--no-oidn", action="store_true", help="do not time OIDN")
    o = b.add_argument_group("out of core (--out-of-core: streamed denoise vs in memory)")
    o.add_argument("--out-of-core", action="store_true",
                   help="time `denoise` on a large stack on disk, streamed and in memory, "
                        "each in its own process, with their peak memory")
    o.add_argument("--width", type=_positive_int, default=3840, help="(default: %(default)s)")
    o.add_argument("--height", type=_positive_int, default=2160, help="(default: %(default)s)")
    o.add_argument("--frames", type=_positive_int, default=16, help="(default: %(default)s)")
    o.add_argument("--radius", type=_nonneg_int, default=3, help="(default: %(default)s)")
    o.add_argument("--tile-rows", type=_positive_int, default=None,
                   help="strip rows of the streamed run (default: denoise's)")
    o.add_argument("--workdir", default="out/bench-ooc",
                   help="where the synthetic stack (kept for reruns) and outputs go "
                        "(default: %(default)s)")

    e = sub.add_parser("eval", help="compare with today's denoisers against a reference",
                       description="Render (cached) and denoise scenes with every method under "
                                   "one sample budget; write DIR/index.html, results.json, "
                                   "results.md.")
    e.add_argument("scenes", nargs="*",
                   help="Mitsuba XML files or built-in names (default: the built-ins and "
                        "../shared/scenes where present)")
    e.add_argument("--out", "-o", required=True, help="report folder (also holds the cache)")
    e.add_argument("--config", default="quick", help="quick, full, or a JSON file "
                                                     "(default: %(default)s)")
    e.add_argument("--no-progress", action="store_true", help="no progress bars")

    im = sub.add_parser("import", help="build a stack from other renderers' EXR frames",
                        description="Build a stack directory from per-frame EXR files of "
                                    "Blender Cycles, pbrt-v4, Mitsuba 3 or shiftstack, in "
                                    "the order given.")
    im.add_argument("frames", nargs="+", help="the frames' EXR files, in frame order")
    im.add_argument("--out", "-o", required=True, help="stack directory to write (new)")
    im.add_argument("--layout", default="auto",
                    choices=("auto", "shiftstack", "cycles", "pbrt", "mitsuba"),
                    help="channel layout of the files (default: %(default)s, detected)")
    im.add_argument("--offsets", default="auto",
                    help="a file with one 'x y' line per frame, hammersley, none, or auto: "
                         "the files' shiftstack.offset header attribute, else hammersley "
                         "(default: %(default)s)")

    bt = sub.add_parser("batch", help="render (and denoise) many stacks on a cluster",
                        description="Render every stack of a JSON job file together, so that "
                                    "the cluster stays busy, then denoise those that ask for "
                                    "it; print what was rendered, skipped and failed.")
    bt.add_argument("jobfile", help='JSON: {"jobs": [{"scene": ..., "out": ..., "frames": 16, '
                                    '"spp": 4, "width": ..., "seed": 0, "reference_spp": ..., '
                                    '"denoise": {"out": "denoised.exr", "png": ...}}, ...]}')
    _add_cluster_args(bt, "frames, reference passes and strips", default="local")
    bt.add_argument("--render-threads", type=_positive_int, default=None,
                    help="Mitsuba threads per worker (default: all cores); 1 makes frames "
                         "bitwise reproducible")
    bt.add_argument("--json", default=None, help="also write the summary to this JSON file")
    bt.add_argument("--no-progress", action="store_true", help="no progress bar")

    w = sub.add_parser("watch", help="update the previews of a stack while it renders",
                       description="Next to a render (by shiftstack or by any tool that writes "
                                   "a stack directory), rewrite DIR/preview/ each time a frame "
                                   "arrives: average and filtered images over the frames so "
                                   "far, and progress.json. Ends when the render is complete.")
    w.add_argument("stack", help="stack directory (it may not exist yet)")
    w.add_argument("--interval", type=_positive_float, default=1.0,
                   help="seconds between looks at the stack (default: %(default)s)")
    w.add_argument("--once", action="store_true", help="update once and exit")
    w.add_argument("--timeout", type=_positive_float, default=None,
                   help="give up after this many seconds (default: wait for the render)")
    _add_filter_args(w)

    v = sub.add_parser("view", help="watch a stack in the browser as it renders",
                       description="Serve a local page (127.0.0.1 only, no external assets) "
                                   "that shows the average and filtered images as frames "
                                   "arrive, with a before/after split, exposure and zoom.")
    v.add_argument("stack", help="stack directory (rendering or finished)")
    v.add_argument("--port", type=_nonneg_int, default=8000,
                   help="port on 127.0.0.1, 0 for any free one (default: %(default)s)")
    v.add_argument("--no-update", action="store_true",
                   help="only show the previews; do not make them when another process "
                        "(render --preview, watch) does not")
    _add_filter_args(v)

    i = sub.add_parser("info", help="describe a stack directory")
    i.add_argument("stack", help="stack directory (or its stack.json)")
    i.add_argument("--json", action="store_true", help="machine-readable output")
    return parser


def _add_cluster_args(p: argparse.ArgumentParser, what: str, default: str | None = None) -> None:
    g = p.add_argument_group("scale-out on Dask")
    g.add_argument("--cluster", default=default, metavar="local[:N]|ADDRESS",
                   help=f"run the {what} as Dask tasks: on a local cluster of N worker "
                        "processes, or on the scheduler at ADDRESS"
                        + (" (default: %(default)s)" if default else ""))
    g.add_argument("--transfer", choices=("shared", "send"), default="shared",
                   help="shared: workers read and write the stack directory under the same "
                        "path; send: data travels through the scheduler (default: %(default)s)")


def _filter_params(a: argparse.Namespace) -> dict[str, Any]:
    """The filter parameters of `_add_filter_args`, as keyword arguments."""
    return {k: getattr(a, k) for k in ("mode", "radius", "sigma", "k_tex", "k_col", "z_max",
                                        "n_max", "k_s", "tonemap", "exposure", "color_space",
                                        "search_radius")}


def _check_writable(path: str | None) -> None:
    if path is None:
        return
    parent = Path(path).resolve().parent
    if not parent.is_dir():
        raise UsageError(f"{path}: output folder {parent} does not exist")
    if Path(path).is_dir():
        raise UsageError(f"{path}: is a folder, expected a file name")
    if not os.access(parent, os.W_OK):
        raise UsageError(f"{path}: cannot write into {parent}")


def cmd_render(a: argparse.Namespace) -> int:
    from .render import RenderJob, render_stack

    kwargs = dict(frames=a.frames, spp=a.spp, offsets=a.offsets, width=a.width,
                  height=a.height, seed=a.seed, variant=a.variant,
                  reference_spp=a.reference_spp, threads=a.render_threads,
                  renderer=a.renderer)
    failures: list[Any] = []
    if a.cluster:
        from .cluster import connect, render_on_cluster

        if a.preview:
            raise UsageError("--preview runs with a local render; with --cluster, run "
                             "`shiftstack watch OUT` next to it")
        with connect(a.cluster) as client:
            job = RenderJob(a.scene, a.out, **kwargs)
            s, failures = render_on_cluster(client, job, transfer=a.transfer,
                                            progress=not a.no_progress)
    else:
        s = render_stack(a.scene, a.out, progress=not a.no_progress, preview=a.preview, **kwargs)
    print(f"{s.out}: {len(s.rendered)} frames rendered, {len(s.skipped)} skipped, "
          f"reference {s.reference}, {s.seconds:.1f} s ({s.variant})")
    if failures:
        for f in failures:
            print(f"  failed: {f.frame}: {f.error}", file=sys.stderr)
        print(f"shiftstack render: error: {len(failures)} task(s) failed after retries; "
              "run the same command again to retry them", file=sys.stderr)
        return EXIT_USAGE
    return EXIT_OK


def cmd_batch(a: argparse.Namespace) -> int:
    from .cluster import connect, read_jobfile, run_batch

    if a.json:
        _check_writable(a.json)
    jobs = read_jobfile(a.jobfile)
    t0 = time.perf_counter()
    with connect(a.cluster) as client:
        summary = run_batch(client, jobs, transfer=a.transfer, progress=not a.no_progress,
                            threads=a.render_threads)
    summary["seconds"] = round(time.perf_counter() - t0, 2)
    for row in summary["jobs"]:
        if row["status"] == "refused":
            print(f"  {row['name']:<20} refused: {row['error']}")
            continue
        line = (f"  {row['name']:<20} {row['status']:<7} {row['rendered']} rendered, "
                f"{row['skipped']} skipped, reference {row['reference']}")
        if "denoised" in row:
            line += f", denoised in {row['denoised']['seconds']:.1f} s"
        print(line)
        for f in row["failed"]:
            print(f"    failed: {f}")
    print(f"{len(jobs)} jobs, {summary['failed']} with failures, {summary['seconds']:.1f} s")
    if a.json:
        from .atomic import write_text_atomic

        write_text_atomic(a.json, json.dumps(summary, indent=2) + "\n")
    return EXIT_USAGE if summary["failed"] else EXIT_OK


def cmd_denoise(a: argparse.Namespace) -> int:
    from .stackdir import stack_dir
    from .stream import denoise_stack_dir

    for p in (a.out, a.png, a.noisy_png):
        _check_writable(p)
    if a.frames_out and a.mode != "shift":
        raise UsageError(f"--frames-out writes the filtered frames F_k of mode shift; mode "
                         f"{a.mode} has none (add --mode shift)")
    if a.frames_out and Path(a.frames_out).exists() and not Path(a.frames_out).is_dir():
        raise UsageError(f"{a.frames_out}: exists and is not a folder")
    reference = None
    if a.ref != "none":
        reference = stack_dir(a.stack) / "reference.exr" if a.ref == "auto" else Path(a.ref)
        if a.ref == "auto" and not reference.is_file():
            reference = None
    params = _filter_params(a)
    with contextlib.ExitStack() as stack:
        client = None
        if a.cluster:
            from .cluster import connect

            client = stack.enter_context(connect(a.cluster))
        res = denoise_stack_dir(a.stack, out=a.out, png=a.png, noisy_png=a.noisy_png,
                                frames_out=a.frames_out, reference=reference,
                                tile_rows=a.tile_rows, threads=a.threads,
                                progress=not a.no_progress, cluster=client,
                                transfer=a.transfer if client else "send", **params)
    window = (f"search radius {a.search_radius}" if a.mode == "adaptive" else f"r={a.radius}")
    msg = (f"{a.out}: {res.width}x{res.height}, K={res.frames}, mode {a.mode}, {window}: "
           f"{res.seconds:.2f} s in {res.strips} strip{'s' if res.strips > 1 else ''} of "
           f"{res.tile_rows} rows")
    if res.nonfinite or res.nonfinite_aux:
        msg += (f"; replaced {res.nonfinite} non-finite colour samples and "
                f"{res.nonfinite_aux} non-finite albedo/normal values")
    print(msg)
    if res.metrics is not None:
        print("                 PSNR (dB, LDR)   relMSE (HDR)")
        for name, m in res.metrics.items():
            print(f"  {name:<11}{m['psnr']:16.2f}   {m['relmse']:12.5f}")
    return EXIT_OK


def cmd_watch(a: argparse.Namespace) -> int:
    from .preview import watch

    params = _filter_params(a)
    n = watch(a.stack, interval=a.interval, once=a.once, timeout=a.timeout, threads=a.threads,
              **params)
    print(f"{a.stack}: {n} preview update{'s' if n != 1 else ''}")
    return EXIT_OK


def cmd_view(a: argparse.Namespace) -> int:
    from .viewer import serve

    params = _filter_params(a)
    try:
        serve(a.stack, port=a.port, update=not a.no_update, threads=a.threads, **params)
    except KeyboardInterrupt:
        pass
    return EXIT_OK


def cmd_info(a: argparse.Namespace) -> int:
    from .stackdir import stack_dir, frame_path, load_frame, read_manifest

    d = stack_dir(a.stack)
    m = read_manifest(d)
    for f in m.frames:
        load_frame(frame_path(d, f.file), m.width, m.height)
    info: dict[str, Any] = {
        "path": str(d),
        "width": m.width,
        "height": m.height,
        "frames": len(m.frames),
        "frames_planned": m.extra.get("frames_planned", len(m.frames)),
        "offsets": [list(f.offset) for f in m.frames],
        "spp": [f.extra.get("spp") for f in m.frames],
        "renderer": m.extra.get("renderer"),
        "scene": m.extra.get("scene"),
        "reference": m.extra.get("reference"),
    }
    if a.json:
        print(json.dumps(info, indent=2))
        return EXIT_OK
    spp = [s for s in info["spp"] if s is not None]
    print(f"{d}: {m.width}x{m.height}, {len(m.frames)} of {info['frames_planned']} frames"
          + (f", {sum(spp)} spp in total" if spp else ""))
    if info["renderer"]:
        r = info["renderer"]
        print(f"  renderer: {r.get('name')} {r.get('version', '')} {r.get('variant', '')}")
    if info["scene"]:
        print(f"  scene: {info['scene'].get('name')}")
    if info["reference"]:
        print(f"  reference: {info['reference'].get('file')} "
              f"({info['reference'].get('spp')} spp)")
    for f in m.frames:
        print(f"  {f.file}  offset ({f.offset[0]:+.4f}, {f.offset[1]:+.4f})"
              + (f"  {f.extra['spp']} spp" if "spp" in f.extra else ""))
    return EXIT_OK


def cmd_bench(a: argparse.Namespace) -> int:
    from .bench import main_bench

    if a.json:
        _check_writable(a.json)
    if a.out_of_core:
        from .bench_stream import OutOfCoreConfig, main_out_of_core

        Path(a.workdir).mkdir(parents=True, exist_ok=True)
        cfg = OutOfCoreConfig(width=a.width, height=a.height, frames=a.frames, radius=a.radius,
                              tile_rows=a.tile_rows, workdir=a.workdir)
        return main_out_of_core(cfg, a.json)
    return main_bench(a.size, a.quick, a.full, a.json, a.no_oidn)


def cmd_eval(a: argparse.Namespace) -> int:
    from .evaluation.config import default_scenes, load_config
    from .evaluation.runner import run_eval

    cfg = load_config(a.config)
    scenes = a.scenes or default_scenes(cfg)
    res = run_eval(scenes, a.out, cfg, progress=not a.no_progress)
    done = sum(1 for r in res["rows"] if "flip" in r)
    skipped = sum(1 for r in res["rows"] if "skipped" in r)
    print(f"{a.out}/index.html: {len(res['scenes'])} scenes, {done} results, {skipped} skipped, "
          f"{res['seconds']:.0f} s")
    return EXIT_OK


def cmd_import(a: argparse.Namespace) -> int:
    from .importers import import_frames

    r = import_frames(a.frames, a.out, layout=a.layout, offsets=a.offsets)
    print(f"{r['out']}: {r['frames']} frames imported ({', '.join(r['layouts'])}), "
          f"offsets from {r['offsets']}")
    return EXIT_OK


COMMANDS = {"render": cmd_render, "denoise": cmd_denoise, "info": cmd_info, "bench": cmd_bench,
            "eval": cmd_eval, "import": cmd_import, "watch": cmd_watch,
            "view": cmd_view, "batch": cmd_batch}


def main(argv: list[str] | None = None) -> int:
    from .errors import ShiftstackError

    parser = build_parser()
    a = parser.parse_args(argv)
    try:
        return COMMANDS[a.command](a)
    except (UsageError, ShiftstackError, ValueError, OSError) as e:
        print(f"shiftstack {a.command}: error: {' '.join(str(e).split())}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"shiftstack {a.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # a bug: say so in one line, traceback on request
        if os.environ.get("SHIFTSTACK_DEBUG"):
            raise
        print(f"shiftstack {a.command}: internal error: {type(e).__name__}: {e} "
              "(set SHIFTSTACK_DEBUG=1 for a traceback)", file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
