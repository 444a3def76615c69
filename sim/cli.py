"""The ``akcel`` command line.

Subcommands live beside this file: ``render``, ``compare`` and ``scenes`` here;
``texture`` in :mod:`sim.cli_texture`; ``export`` and ``synth`` in :mod:`sim.cli_fpga`.
Each of those modules has ``add_parser(subparsers)``, which registers its commands with
a ``func`` default that takes the parsed arguments and returns an exit code.

Errors that a user can cause (a bad file, a value out of range) are ``AkcelError``
subclasses or ``ValueError``s and are printed as one line, ``akcel: error: ...``,
with exit code 2; a traceback means a bug in akcel.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from model.errors import AkcelError
from model.fixed import FixedRangeError

_COMMAND_MODULES = ("sim.cli_texture", "sim.cli_fpga")

BACKENDS = ("model", "rtl", "fixed")
ENGINES = ("auto", "pysim", "compiled")


def _parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = text.lower().split("x")
        size = int(w), int(h)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--size must look like 320x240, not {text!r}") from None
    if not (1 <= size[0] <= 4096 and 1 <= size[1] <= 4096):
        raise argparse.ArgumentTypeError(f"--size {text}: width and height must be in 1..4096")
    return size


def cmd_render(args) -> int:
    from .render import render_command

    return render_command(args)


def cmd_compare(args) -> int:
    from .compare import compare_images, diff_heatmap, format_summary, load_rgb, save_png

    a = load_rgb(args.a)
    b = load_rgb(args.b)
    stats = compare_images(a, b)
    print(format_summary(stats))
    if args.diff:
        save_png(args.diff, diff_heatmap(a, b))
        print(f"diff heatmap: {args.diff}")
    if args.min_psnr is not None and stats["psnr_db"] < args.min_psnr:
        print(f"akcel: PSNR below the required {args.min_psnr} dB", file=sys.stderr)
        return 1
    return 0


def cmd_scenes(args) -> int:
    from model.scenes import list_scenes

    for name, description in list_scenes():
        print(f"{name:20s} {description}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="akcel",
        description="A cycle-approximate 2000-era 3D accelerator: RTL, golden models, simulator.",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    r = sub.add_parser(
        "render",
        help="render a scene through the golden model, the RTL or the bit-exact integer model",
        description="Render SCENE (a built-in name, see 'akcel scenes', or a JSON scene file). "
        "--backend rtl simulates the RTL cycle by cycle and writes frame.png, golden.png, "
        "diff.png and report.json to --out.",
    )
    r.add_argument("scene", nargs="?", default="demo", help="built-in scene name or JSON file")
    r.add_argument("--backend", choices=BACKENDS, default="model")
    r.add_argument(
        "--engine",
        choices=ENGINES,
        default="auto",
        help="RTL simulator: Amaranth's pysim, the compiled engine (Verilator), or auto: "
        "pysim for frames up to 64x64 pixels a pass, compiled above (rtl backend)",
    )
    r.add_argument("--size", type=_parse_size, metavar="WxH", help="override the scene's size")
    r.add_argument(
        "--aa",
        metavar="MODE",
        help="override the AA mode: none, ogss2, rgss2, rgss4, grid4, grid16, jitterN",
    )
    r.add_argument(
        "--pipes",
        type=int,
        choices=(1, 2, 4),
        default=1,
        help="fragment pipes in the RTL top (rtl backend)",
    )
    r.add_argument("--save-passes", action="store_true", help="also write each AA pass as a PNG")
    r.add_argument("--vcd", metavar="FILE", help="dump a waveform of the RTL run (rtl backend)")
    r.add_argument(
        "--vcd-window",
        metavar="START:END",
        help="cycle window of the waveform dump (default: the first 2000 cycles)",
    )
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.add_argument("--out", default="out", metavar="DIR", help="output folder (default: out)")
    r.set_defaults(func=cmd_render)

    c = sub.add_parser(
        "compare",
        help="compare two images: PSNR, max error, diff heatmap",
        description="Compare A.png with B.png: PSNR, max absolute error per "
        "channel, count of differing pixels; --diff writes a heatmap.",
    )
    c.add_argument("a", metavar="A.png")
    c.add_argument("b", metavar="B.png")
    c.add_argument("--diff", metavar="D.png", help="write a diff heatmap here")
    c.add_argument("--min-psnr", type=float, metavar="DB", help="exit 1 below this PSNR")
    c.set_defaults(func=cmd_compare)

    s = sub.add_parser("scenes", help="list the built-in scenes")
    s.set_defaults(func=cmd_scenes)

    for modname in _COMMAND_MODULES:
        try:
            mod = importlib.import_module(modname)
        except ModuleNotFoundError as exc:
            if exc.name != modname:
                raise
            continue
        mod.add_parser(sub)
    return p


def user_errors() -> tuple[type[BaseException], ...]:
    """Exception types that mean bad input, not a bug: printed as one line."""
    from .compare import ImageError

    return (AkcelError, FixedRangeError, ImageError, FileNotFoundError)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except user_errors() as exc:
        print(f"akcel: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("akcel: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
