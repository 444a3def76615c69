"""The rasterizer's ``idle`` port: high exactly when no command is buffered or walked and
no fragment is offered, so the top can tell when a draw has left the rasterizer."""

import numpy as np
import pytest

from hdl.raster import Rasterizer, command_layout, fragment_layout
from model.raster_int import rasterize_commands, stream_cycles
from model.setup import gouraud_attributes, setup_triangles
from sim.streams import pack, run_streams, unpack


def _commands(xy, seed=0, scissor=(0, 0, 20, 16)):
    rng = np.random.default_rng(seed)
    t = len(xy)
    attrs = gouraud_attributes(rng.uniform(0, 1, (t, 3, 3)), rng.uniform(0, 1, (t, 3)))
    return setup_triangles(xy, attrs, scissor=scissor)


def _run_watching_idle(cmds, seed, valid_prob, ready_prob):
    """Run the RTL; per clock (sampled before the edge): idle, cmd taken, frag taken, frag
    valid."""
    want = rasterize_commands(cmds)
    dut = Rasterizer(cmds.fmt)
    log = []

    async def watch(ctx):
        while True:
            *_, idle, cv, cr, fv, fr = await ctx.tick().sample(
                dut.idle, dut.cmd.valid, dut.cmd.ready, dut.frag.valid, dut.frag.ready
            )
            log.append((idle, cv & cr, fv & fr, fv))

    run = run_streams(
        dut,
        {"cmd": pack(command_layout(cmds.fmt), cmds.fields())},
        {"frag": len(want)},
        seed=seed,
        valid_prob=valid_prob,
        ready_prob=ready_prob,
        extra_processes=[watch],
        drain=64,  # the last command's empty rows follow its last fragment
    )
    got = unpack(fragment_layout(cmds.fmt), run.outputs["frag"])
    for k, v in want.fields().items():
        assert np.array_equal(got[k], v), k
    return np.array(log, dtype=np.int64), want, run


def _check_idle_rules(log, want, ncmds):
    idle, cmd_t, frag_t, frag_v = log.T
    per_cmd = np.bincount(want.cmd, minlength=ncmds)
    # fragments owed by the commands accepted before each clock, and fragments delivered
    accepted = np.concatenate([[0], np.cumsum(cmd_t)[:-1]])
    owed = np.concatenate([[0], np.cumsum(per_cmd)])[accepted]
    delivered = np.concatenate([[0], np.cumsum(frag_t)[:-1]])
    assert idle[0] == 1, "idle after reset"
    assert idle[-1] == 1, "idle once everything is delivered"
    busy = owed > delivered
    assert not np.any(idle[busy] == 1), "idle while fragments are owed"
    assert not np.any(idle[frag_v == 1] == 1), "idle while a fragment is offered"
    # a command accepted in clock i is inside (buffered) in clock i + 1
    took = np.nonzero(cmd_t)[0]
    assert np.all(idle[took + 1] == 0)


@pytest.mark.parametrize("valid_prob,ready_prob", [(1.0, 1.0), (0.5, 0.6), (0.9, 0.3)])
def test_idle_follows_the_work(valid_prob, ready_prob):
    rng = np.random.default_rng(3)
    xy = rng.uniform(-2, 22, (14, 3, 2))
    cmds = _commands(xy, 1)
    log, want, _ = _run_watching_idle(cmds, 4, valid_prob, ready_prob)
    assert len(want) > 100
    _check_idle_rules(log, want, len(cmds))
    # with gaps in the command stream the rasterizer goes idle between commands
    if valid_prob < 1.0:
        first, last = np.nonzero(log[:, 1])[0][[0, -1]]
        assert np.any(log[first:last, 0] == 1)


def test_idle_waits_for_empty_rows_of_the_last_command():
    # the last command is a sliver whose box has rows that cover nothing: its walk ends
    # after its last fragment, and idle must stay low until it does
    xy = np.array(
        [
            [[1.2, 1.3], [9.7, 2.1], [4.4, 8.8]],
            [[2.0, 3.0], [15.0, 13.0], [2.2, 3.6]],
        ]
    )
    cmds = _commands(xy, 2)
    assert len(cmds) == 2
    log, want, run = _run_watching_idle(cmds, 5, 1.0, 1.0)
    _check_idle_rules(log, want, len(cmds))
    idle = log[:, 0]
    start = np.nonzero(log[:, 1])[0][0]
    rise = start + 1 + np.nonzero(idle[start + 1 :] == 1)[0][0]
    # idle rises exactly when the block is done by the cycle model (the full-rate count
    # from the first command offered to the last fragment taken and the walker idle)
    assert rise - start == stream_cycles(cmds)
    assert rise > np.nonzero(log[:, 2])[0][-1] + 1  # later than the last fragment's clock
