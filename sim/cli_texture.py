"""``akcel texture encode|decode``: PNG <-> DXT1 DDS, decoded by the model or the RTL.

``akcel texture decode IN.dds OUT.png --backend rtl`` streams every texel of the texture
through the Amaranth decoder (:class:`hdl.dxt1.DXT1Decoder`, 4 lanes) in pysim, cycle by
cycle, and rebuilds the image from the decoder's output stream; the PNG it writes is
byte-identical to ``--backend model``'s (the same pixels, written the same way).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from model import dxt1
from model.errors import AkcelError


class TextureError(AkcelError):
    """An input image cannot be used as a texture."""


def load_image(path: str | Path) -> np.ndarray:
    """A PNG (or any Pillow image) as uint8 RGB, or RGBA when it has transparency."""
    from PIL import Image

    path = Path(path)
    if not path.exists():
        raise TextureError(f"{path}: no such file")
    try:
        with Image.open(path) as im:
            has_alpha = im.mode in ("RGBA", "LA", "PA") or "transparency" in im.info
            return np.asarray(im.convert("RGBA" if has_alpha else "RGB"), dtype=np.uint8)
    except OSError as exc:
        raise TextureError(f"{path}: not an image Pillow can read ({exc})") from None


def save_texture_png(path: str | Path, rgba: np.ndarray) -> None:
    """Write decoded texels: RGB when every texel is opaque, else RGBA."""
    from PIL import Image

    arr = np.ascontiguousarray(rgba)
    if np.all(arr[..., 3] == 255):
        arr = np.ascontiguousarray(arr[..., :3])
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(arr).save(path, optimize=False)


def decode_rtl(
    blocks: np.ndarray,
    width: int,
    height: int,
    mode: str = "ideal",
    alpha: bool = True,
    progress: bool = True,
    seed: int = 0,
    valid_prob: float = 1.0,
    ready_prob: float = 1.0,
):
    """Decode a texture through the RTL decoder (pysim, 4 lanes): ``(H, W, 4)`` uint8 and
    the simulated cycle count. Texels are requested in raster order, four per clock."""
    from hdl.dxt1 import DXT1Decoder, request_words, texels_from_words
    from sim.streams import run_streams

    lanes = 4
    yy, xx = np.mgrid[0:height, 0:width]
    yy, xx = yy.reshape(-1), xx.reshape(-1)
    n = len(xx)
    pad = (-n) % lanes  # the last payload is filled with repeats of texel 0 and dropped
    yy = np.concatenate([yy, np.zeros(pad, int)])
    xx = np.concatenate([xx, np.zeros(pad, int)])
    words = request_words(blocks[yy // 4, xx // 4], xx % 4, yy % 4, lanes)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n, unit="texel", desc=f"rtl decode ({mode}, {lanes} lanes)")

    def report(done, total):
        if bar is not None:
            bar.update(done * lanes - bar.n)

    run = run_streams(
        DXT1Decoder(mode, lanes, alpha=alpha),
        {"i": words},
        {"o": len(words)},
        seed=seed,
        valid_prob=valid_prob,
        ready_prob=ready_prob,
        progress=report,
    )
    if bar is not None:
        bar.update(n - bar.n)
        bar.close()
    texels = texels_from_words(run.outputs["o"], lanes)[:n]
    return texels.reshape(height, width, 4), run.cycles


def cmd_encode(args) -> int:
    from model.dds import encode_dds

    img = load_image(args.input)
    t0 = time.perf_counter()
    tex = encode_dds(args.output, img, mode=args.mode, mips=args.mips, dx10=args.dx10)
    dt = time.perf_counter() - t0
    dec = dxt1.decode(tex.levels[0], tex.width, tex.height, args.mode)
    print(
        f"{args.input}: {tex.width}x{tex.height}, {len(tex.levels)} mip level(s), "
        f"encoded for the {args.mode!r} decoder in {dt:.2f} s; PSNR "
        f"{dxt1.psnr(dec, img):.2f} dB (level 0) -> {args.output}"
    )
    return 0


def cmd_decode(args) -> int:
    from model.dds import DDSError, read_dds

    tex = read_dds(args.input)
    if not 0 <= args.level < len(tex.levels):
        raise DDSError(
            f"{args.input}: --level {args.level}, the file has mip levels 0..{len(tex.levels) - 1}"
        )
    w, h = tex.level_size(args.level)
    blocks = tex.levels[args.level]
    alpha = not args.no_alpha
    t0 = time.perf_counter()
    if args.backend == "model":
        rgba = dxt1.decode(blocks, w, h, args.mode, alpha)
        how = "model"
    else:
        rgba, cycles = decode_rtl(blocks, w, h, args.mode, alpha, progress=not args.no_progress)
        how = f"RTL (pysim, {cycles} cycles)"
    dt = time.perf_counter() - t0
    save_texture_png(args.output, rgba)
    print(
        f"{args.input}: {w}x{h} level {args.level} decoded by the {args.mode!r} {how} "
        f"in {dt:.2f} s -> {args.output}"
    )
    return 0


def add_parser(subparsers) -> None:
    t = subparsers.add_parser(
        "texture",
        help="DXT1 textures: encode PNG -> DDS, decode DDS -> PNG (model or RTL)",
        description="Encode images to DXT1 DDS files and decode them, with any of the "
        "bit-exact decoder modes, through the integer model or the RTL decoder.",
    )
    sub = t.add_subparsers(dest="texture_command", required=True, metavar="ACTION")

    e = sub.add_parser(
        "encode",
        help="encode IN.png to a DXT1 OUT.dds",
        description="Encode an image to DXT1 (BC1); transparent texels "
        "(alpha < 128) use the 3-colour blocks' transparent code.",
    )
    e.add_argument("input", metavar="IN.png")
    e.add_argument("output", metavar="OUT.dds")
    e.add_argument(
        "--mode",
        choices=dxt1.DXT1_MODES,
        default="ideal",
        help="the decoder the encoder optimizes for (default: ideal)",
    )
    e.add_argument("--mips", action="store_true", help="also write the full mip chain")
    e.add_argument(
        "--dx10", action="store_true", help="write the DX10 extended header (DXGI 71, BC1_UNORM)"
    )
    e.set_defaults(func=cmd_encode)

    d = sub.add_parser(
        "decode",
        help="decode a DXT1 IN.dds to OUT.png",
        description="Decode a DXT1 DDS file. --backend rtl runs the "
        "Amaranth decoder cycle by cycle (pysim) and rebuilds the image from "
        "its output stream.",
    )
    d.add_argument("input", metavar="IN.dds")
    d.add_argument("output", metavar="OUT.png")
    d.add_argument(
        "--mode", choices=dxt1.DXT1_MODES, default="ideal", help="decoder variant (default: ideal)"
    )
    d.add_argument("--backend", choices=("model", "rtl"), default="model")
    d.add_argument("--level", type=int, default=0, help="mip level to decode (default 0)")
    d.add_argument(
        "--no-alpha",
        action="store_true",
        help="texture without alpha: the transparent code decodes opaque black",
    )
    d.add_argument("--no-progress", action="store_true", help="no progress bar (rtl)")
    d.set_defaults(func=cmd_decode)
