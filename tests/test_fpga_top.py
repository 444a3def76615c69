"""The accelerator top in the block registry (issue 8's top targets): ``top`` is the full
path every full scene uses, ``top_gouraud`` the Gouraud-only one, ``top4`` four full pipes.

Construction only in the quick suite (elaborating the full top takes tens of seconds);
its export and lint run in tests/test_fpga_blocks.py's slow suite, its synthesis in
bench/bench_synth_top.py.
"""

from __future__ import annotations

import json

import pytest

from hdl.registry import BLOCKS, RegistryError, get_block, parse_params
from hdl.top import AcceleratorTop, MultiPipeTop, TopConfig
from model.errors import ConfigError
from sim.cli import main

FULL = TopConfig(tmus=2, lights=2, specular="blinn", accum=True, accum_max_weight=16)


def _build(name: str, params: str | None = None):
    """``get_block(name).build(params)``, looked at but never elaborated: silenced, so
    Amaranth does not warn that it was created but never used."""
    top = get_block(name).build(params)
    for t in (top, *getattr(top, "pipe_tops", ())):
        t._MustUse__silence = True
    return top


def test_top_is_the_full_pipe():
    top = _build("top")
    assert type(top) is AcceleratorTop and top.pipes == 1
    assert top.config == FULL
    # every unit of the full path is built: its counters and memory clients are there
    assert top.config.stages == ("texcoord", "tmu0", "tmu1", "lighting")
    # (the top may add clients of its own, e.g. a fill unit)
    assert {"depth", "color", "tex0", "tex1", "accum"} <= set(top.config.clients)
    names = set(top.counter_names())
    for stage in ("texcoord", "tmu0", "tmu1", "lighting"):
        assert f"{stage}_busy" in names, stage
    assert "accum_busy" in names and "mem_tex1_" in " ".join(names)


def test_gouraud_top_and_four_pipes():
    gouraud = _build("top_gouraud")
    assert type(gouraud) is AcceleratorTop and gouraud.config == TopConfig()
    assert gouraud.config.stages == () and "tmu0_busy" not in gouraud.counter_names()
    top4 = _build("top4")
    assert type(top4) is MultiPipeTop and top4.pipes == 4 and top4.config == FULL
    assert all(p.config == FULL for p in top4.pipe_tops)
    assert "cmd3" in top4.signature.members and "ext3" in top4.signature.members
    assert _build("top4_gouraud").config == TopConfig()


def test_top_params_and_recorded_config():
    top = _build("top", "addr_bits=22,queue_depth=8")
    assert top.addr_bits == 22 and top.queue_depth == 8 and top.config == FULL
    shown = get_block("top").defaults()["config"]
    assert shown == repr(FULL) and "tmus=2" in shown and "accum_max_weight=16" in shown
    assert "tmus=0" in get_block("top_gouraud").defaults()["config"]
    with pytest.raises(RegistryError, match="'config'.*cannot be set.*top_gouraud"):
        parse_params("top", "config=gouraud")
    with pytest.raises(ConfigError, match="pipes=3"):
        get_block("top4").build("pipes=3")
    with pytest.raises(ConfigError, match="side_depth=4: allowed 8..4096"):
        TopConfig(tmus=2, side_depth=4)


def test_cli_top_config_error(tmp_path, capsys):
    assert main(["export", "top", "--params", "config=x", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "'config'" in err and "Traceback" not in err
    assert not list(tmp_path.iterdir())


def test_registry_lists_the_tops(capsys):
    for name in ("top", "top_gouraud", "top4", "top4_gouraud"):
        assert name in BLOCKS
    assert main(["blocks"]) == 0
    out = capsys.readouterr().out
    assert "top_gouraud" in out and "not available" not in out.split("top_gouraud")[1][:200]


@pytest.mark.slow
def test_gouraud_top_exports_and_lints(tmp_path):
    from sim.fpga import LINT_EXPLANATIONS, export_block

    desc = export_block("top_gouraud", None, tmp_path)
    lint = desc["lint"]
    assert lint["errors"] == [] and lint["defects"] == [], lint
    assert not set(lint["warnings"]) - set(LINT_EXPLANATIONS), lint["warnings"]
    recorded = json.loads((tmp_path / "top_gouraud.json").read_text())["parameters"]
    assert "tmus=0" in recorded["config"]
    assert not any(p["name"].startswith("tmu0_") for p in desc["ports"])
