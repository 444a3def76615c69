"""Progress reporting of the compiled (Verilator) engine: ``CompiledModel.run(progress=)``.

The harness prints ``akcel-progress CYCLE VALUES...`` lines on stderr while it runs;
these tests check that the callable sees them as they come (increasing cycles, values
that match the design at that cycle), that the final call matches the result, that
reporting changes nothing in the run's outcome, and that bad arguments are named.
"""

import io
import re
import time

import pytest
from amaranth.hdl import Module
from amaranth.lib import stream, wiring
from amaranth.lib.wiring import In, Out

from model.errors import AkcelError
from sim.compiled import _BuildTicker, compile_component


class CountTo(wiring.Component):
    """Toy with a long run: takes ``i`` items (counted in ``taken``); ``count`` counts
    the clock edges since reset; ``done`` is 1 once ``count >= target`` (config)."""

    def __init__(self):
        super().__init__(
            {
                "i": In(stream.Signature(8)),
                "target": In(32),
                "count": Out(32),
                "taken": Out(16),
                "done": Out(1),
            }
        )

    def elaborate(self, platform):
        m = Module()
        m.d.comb += self.i.ready.eq(1)
        m.d.sync += self.count.eq(self.count + 1)
        with m.If(self.i.valid):
            m.d.sync += self.taken.eq(self.taken + 1)
        m.d.comb += self.done.eq(self.count >= self.target)
        return m


#: about 0.2-0.5 s of harness time on a loaded CI core (~4 M cycles/s for this toy)
TARGET = 1 << 20


@pytest.fixture(scope="module")
def countto():
    return compile_component(CountTo(), "toy_countto")


def _run(model, **kw):
    return model.run(
        {"i": list(range(100))},
        {},
        config={"target": TARGET},
        wait_for={"done": 1},
        valid_prob=0.5,
        seed=3,
        max_cycles=4 * TARGET,
        **kw,
    )


def test_reports_arrive_while_running_with_the_values_of_that_cycle(countto):
    seen = []

    def progress(cycle, values):
        seen.append((cycle, dict(values), time.perf_counter()))

    t0 = time.perf_counter()
    run = _run(countto, progress=progress, progress_interval=0.01)
    t1 = time.perf_counter()
    assert len(seen) >= 3, seen
    cycles = [c for c, _, _ in seen]
    # increasing; the final call may repeat the last report's cycle (the run's end can
    # fall on a 4096-cycle check: TARGET does)
    assert cycles[:-1] == sorted(set(cycles[:-1])) and cycles[-1] >= cycles[-2]
    # every report but the final one is made on the harness's 4096-cycle clock check
    assert all(c % 4096 == 0 for c in cycles[:-1])
    for cycle, values, _ in seen[:-1]:
        assert set(values) == {"count", "taken", "done"}  # default: every status output
        assert values["count"] == cycle  # one increment per clock edge since reset
        assert values["done"] == int(cycle >= TARGET)
        assert 0 <= values["taken"] <= 100
    # the callable is called while the harness runs, not all at once at the end
    assert seen[0][2] < seen[-1][2] - 0.2 * (t1 - t0)
    # the final call is the run's end
    assert seen[-1][0] == run.cycles
    assert seen[-1][1] == run.signals


def test_reporting_changes_nothing_in_the_run(countto):
    plain = _run(countto)
    seen = []
    shown = _run(
        countto,
        progress=lambda c, v: seen.append((c, v)),
        progress_signals=("count", "taken"),
        progress_interval=0.01,
    )
    assert seen and all(set(v) == {"count", "taken"} for _, v in seen)
    assert shown.cycles == plain.cycles >= TARGET
    assert shown.signals == plain.signals
    assert shown.in_cycles == plain.in_cycles
    assert plain.signals["taken"] == 100


def test_a_raising_callable_stops_the_run(countto):
    class Stop(Exception):
        pass

    def progress(cycle, values):
        raise Stop(cycle)

    big = dict(config={"target": 1 << 30}, max_cycles=1 << 32)
    t0 = time.perf_counter()
    with pytest.raises(Stop):
        countto.run(
            {"i": [1]}, {}, wait_for={"done": 1}, progress=progress, progress_interval=0.01, **big
        )
    # 2**30 cycles would take minutes: the harness process was killed
    assert time.perf_counter() - t0 < 20


def test_progress_true_draws_a_bar(countto, monkeypatch):
    import tqdm

    out = io.StringIO()
    real = tqdm.tqdm
    monkeypatch.setattr(tqdm, "tqdm", lambda *a, **kw: real(*a, file=out, mininterval=0, **kw))
    run = _run(countto, progress=True, progress_signals=["count"], progress_total=TARGET)
    assert run.signals["done"] == 1
    text = out.getvalue()
    assert "toy_countto" in text and "cyc" in text


def test_bad_progress_arguments_are_named(countto):
    with pytest.raises(AkcelError, match="progress_signals 'nope'"):
        _run(countto, progress=lambda c, v: None, progress_signals=["nope"])
    with pytest.raises(AkcelError, match="progress="):
        _run(countto, progress="yes")
    with pytest.raises(AkcelError, match="progress_interval"):
        _run(countto, progress=lambda c, v: None, progress_interval=0)


def test_build_ticker_prints_elapsed_time_and_build_time(capsys):
    with _BuildTicker("toy", True, every=0.02) as ticker:
        ticker.stage = "Verilator running"
        time.sleep(0.15)
        ticker.built(1.25)
    out = capsys.readouterr().out
    assert "akcel: toy: Verilator running," in out
    built = r"built the compiled model of toy in \d+\.\d s \(Verilator and g\+\+: 1\.2 s\)"
    assert re.search(built, out)
    with _BuildTicker("quiet", False, every=0.01) as ticker:
        time.sleep(0.05)
        ticker.built(1.0)
    assert capsys.readouterr().out == ""
