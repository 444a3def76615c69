"""The full top's wide channel set through the rasterizer: colour, specular, Z, the
texture iterators Q, UQ, VQ, the LOD numerators and three tangent-space vectors (23
channels, up to 48 bits each), RTL == integer model under valid gaps and backpressure."""

import numpy as np
import pytest

from hdl.raster import Rasterizer, command_layout, fragment_layout
from model.raster_int import rasterize_commands, stream_cycles
from model.setup import RasterFormat, full_attrs, setup_triangles
from sim.rtl_gouraud import run_rasterizer
from sim.streams import pack, run_streams, unpack

#: the channel list of the brief, in order (name, iterator width, fragment width)
EXPECTED = (
    [(n, 24, 8) for n in ("r", "g", "b", "a", "sr", "sg", "sb")]
    + [("z", 32, 16), ("q", 40, 40), ("uq", 40, 40), ("vq", 40, 40)]
    + [(n, 48, 48) for n in ("nux", "nvx", "nuy", "nvy")]
    + [(f"{v}{c}", 28, 28) for v in ("l0", "l1", "v") for c in "xyz"]
)


def full_format() -> RasterFormat:
    return RasterFormat(attrs=full_attrs(2))


def _attrs(rng, t):
    """Per-vertex values spanning each channel's range (q in (2**-12, 1], u, v up to
    +-60 texture widths times q, LOD numerators up to +-7, unit-ish vectors)."""
    q = rng.uniform(2.0**-11, 1.0, (t, 3))
    q[:, 0] = 1.0  # normalized per triangle: the largest vertex q is 1
    out = {n: rng.uniform(0, 1, (t, 3)) for n in ("r", "g", "b", "a", "sr", "sg", "sb", "z")}
    out["q"] = q
    out |= {n: rng.uniform(-60, 60, (t, 3)) * q for n in ("uq", "vq")}
    out |= {n: rng.uniform(-7, 7, (t, 3)) for n in ("nux", "nvx", "nuy", "nvy")}
    out |= {f"{v}{c}": rng.uniform(-1.5, 1.5, (t, 3)) for v in ("l0", "l1", "v") for c in "xyz"}
    return out


def test_full_format_channels_and_widths():
    fmt = full_format()
    got = [(a.name, a.fmt.width, a.out_width) for a in fmt.attrs]
    assert got == EXPECTED
    # command: box 4 x 12, edges 3 x (36 + 2 x 21), channels 3 x width each
    cmd_bits = 4 * 12 + 3 * (36 + 2 * 21) + 3 * sum(w for _n, w, _o in EXPECTED)
    frag_bits = 2 * 12 + sum(o for _n, _w, o in EXPECTED)
    assert command_layout(fmt).size == cmd_bits == 2574
    assert fragment_layout(fmt).size == frag_bits == 660


@pytest.mark.parametrize("valid_prob,ready_prob", [(1.0, 1.0), (0.7, 0.5)])
def test_full_format_bit_exact(valid_prob, ready_prob):
    rng = np.random.default_rng(70)
    t = 6
    xy = rng.uniform(-2, 13, (t, 3, 2))
    fmt = full_format()
    cmds = setup_triangles(xy, _attrs(rng, t), fmt, scissor=(0, 0, 12, 10))
    want = rasterize_commands(cmds)
    assert len(cmds) >= 4 and len(want) >= 60
    run = run_streams(
        Rasterizer(fmt),
        {"cmd": pack(command_layout(fmt), cmds.fields())},
        {"frag": len(want)},
        seed=71,
        valid_prob=valid_prob,
        ready_prob=ready_prob,
    )
    got = unpack(fragment_layout(fmt), run.outputs["frag"])
    for name, v in want.fields().items():
        bad = np.nonzero(got[name] != v)[0]
        assert bad.size == 0, f"{name}: fragment {bad[0]}: RTL {got[name][bad[0]]} != {v[bad[0]]}"
    # raw channels keep their sign and full width (values on both sides of zero)
    for name in ("uq", "nux", "l0x"):
        assert want.values[name].min() < 0 < want.values[name].max()


def test_full_format_cycle_count_is_the_gouraud_one():
    # the channel count changes widths, not the traversal
    rng = np.random.default_rng(72)
    xy = rng.uniform(-2, 13, (4, 3, 2))
    cmds = setup_triangles(xy, _attrs(rng, 4), full_format(), scissor=(0, 0, 12, 10))
    r = run_rasterizer(cmds)
    assert r.cycles == stream_cycles(cmds) and r.stall == 0
