"""The bench command's plumbing on tiny sizes (no timing is asserted: tests must pass on a
slow, busy machine)."""

from __future__ import annotations

import importlib.util
import json
import math

import numpy as np
import OpenEXR
import pytest

from shiftstack.bench.filter import BenchConfig, run_bench, write_json

from conftest import REPO


def test_bench_reports_every_configuration(tmp_path):
    cfg = BenchConfig(size=24, frames=(1, 4), radii=(1, 2), sizes=(8, 16), repeats=1, crop=8,
                      oidn=False)
    res = run_bench(cfg, log=lambda m: None)
    shift = [(r["frames"], r["radius"]) for r in res.rows if r["mode"] == "shift"]
    noshift = [(r["frames"], r["radius"]) for r in res.rows if r["mode"] == "noshift"]
    assert shift == [(1, 1), (1, 2), (4, 1), (4, 2)] and noshift == [(4, 1), (4, 2)]
    adaptive = [r for r in res.rows if r["mode"] == "adaptive"]
    assert [r["frames"] for r in adaptive] == [4]  # not K = 1: no spread to filter by
    assert adaptive[0]["shift_ratio"] is None  # no shift row with r = 3 to compare with
    for r in res.rows:
        assert r["seconds"] > 0 and math.isfinite(r["weights_per_s"]) and r["oidn_ratio"] is None
    assert [p["kernel"] for p in res.paths][0] == "reference"
    assert [s["size"] for s in res.size_scaling] == [8, 16]
    assert all(s["relative_cost"] > 0 for s in res.size_scaling)
    assert res.thread_scaling[0]["threads"] == 1
    assert all(t["speedup"] > 0 for t in res.thread_scaling)
    write_json(res, tmp_path / "b.json")
    data = json.loads((tmp_path / "b.json").read_text())
    assert data["kernel"] == res.kernel and len(data["rows"]) == 7


def test_each_ratio_is_against_oidn_timed_next_to_it():
    pytest.importorskip("pyoidn", reason="pyoidn is not installed")
    cfg = BenchConfig(size=32, frames=(4,), radii=(1,), sizes=(8,), repeats=2, crop=8)
    res = run_bench(cfg, log=lambda m: None)
    assert res.oidn_seconds and res.oidn_seconds > 0
    assert [r["mode"] for r in res.rows] == ["shift", "noshift", "adaptive"]
    for r in res.rows:
        assert r["oidn_seconds"] > 0 and r["oidn_ratio"] == r["seconds"] / r["oidn_seconds"]


def test_out_of_core_bench_compares_the_same_filter(tmp_path):
    """Both paths of `bench --out-of-core` run the same mode, so their outputs are bitwise
    equal (the CLI's default mode differs from the API's: naming none made them differ)."""
    from shiftstack.bench.out_of_core import OutOfCoreConfig, run_out_of_core

    for mode in ("shift", "adaptive"):
        cfg = OutOfCoreConfig(width=40, height=70, frames=3, tile_rows=32, mode=mode,
                              workdir=str(tmp_path / mode))
        res = run_out_of_core(cfg, log=lambda m: None)
        assert res["identical"], mode
        assert res["config"]["mode"] == mode


def test_out_of_core_bench_takes_the_mode_and_dates_its_record(tmp_path):
    """`bench --out-of-core --mode M` runs M on both paths (the default mode by default), and
    its record carries the day it ran, which the pages citing it name."""
    from shiftstack.cli import main

    out = tmp_path / "ooc.json"
    args = ["bench", "--out-of-core", "--width", "40", "--height", "40", "--frames", "3",
            "--workdir", str(tmp_path / "work"), "--json", str(out)]
    assert main(args + ["--mode", "noshift"]) == 0
    rec = json.loads(out.read_text())
    assert rec["config"]["mode"] == "noshift" and rec["identical"]
    assert len(rec["date"]) == 10 and rec["date"][4] == "-"
    assert main(args) == 0
    assert json.loads(out.read_text())["config"]["mode"] == "adaptive"
    with pytest.raises(SystemExit) as e:
        main(args + ["--mode", "ensemble"])
    assert e.value.code == 2


def test_peak_uses_the_measured_clock():
    """The fraction of peak is taken against the clock the core runs at where it could be
    measured, not /proc/cpuinfo's nominal one (a VM reports its host's counter there)."""
    from shiftstack import _core
    from shiftstack.bench.filter import vector_peak

    hz = _core.clock_hz(20_000, 3)
    if hz is None:
        pytest.skip("no clock measurement on this architecture")
    assert 1e8 < hz < 2e10
    cpu = {"mhz": 1000.0, "measured_mhz": 2500.0}
    assert vector_peak(cpu, "avx512", 2) == 2 * 2500e6 * 16 * 2 * 2
    assert vector_peak({"mhz": 1000.0}, "avx2", 1) == 1000e6 * 8 * 2 * 2
    assert vector_peak({}, "avx2", 1) is None


def _perf_tool(name):
    """A script of tools/perf as a module."""
    spec = importlib.util.spec_from_file_location(name, REPO / "tools" / "perf" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _speed_targets():
    """tools/perf/speed_targets.py, the developers' gate on a bench record."""
    return _perf_tool("speed_targets")


def test_speed_targets_say_what_was_met_and_what_could_not_be_told():
    targets = _speed_targets().targets
    res = {}
    res["rows"] = [{"mode": "shift", "frames": 16, "radius": 3, "oidn_ratio": 4.1},
                {"mode": "shift", "frames": 4, "radius": 3, "oidn_ratio": 0.2},
                {"mode": "noshift", "frames": 16, "radius": 3, "oidn_ratio": None}]
    res["size_scaling"] = [{"ns_per_pixel": 100.0, "relative_cost": 100 / 110},
                        {"ns_per_pixel": 120.0, "relative_cost": 120 / 110}]
    res["thread_scaling"] = [{"threads": 1, "seconds": 1.0, "speedup": 1.0},
                          {"threads": 2, "seconds": 0.5, "speedup": 2.0}]
    got = {t["name"].split(" time")[0].split(",")[0]: t for t in targets(res)}
    assert got["shift K=16 r=3"]["met"] is False and got["shift K=4 r=3"]["met"] is True
    assert got["noshift K=16 r=3"]["met"] is None  # no OIDN next to it
    sizes = got["cost per pixel across sizes"]
    assert sizes["measured"] == pytest.approx(10 / 110) and sizes["met"] is True
    threads = got["2 threads against 1"]
    assert threads["measured"] == 2.0 and threads["met"] is True
    # More cores: the target is about 2 threads, whatever all of them give.
    res["thread_scaling"] = [{"threads": 1, "seconds": 1.0, "speedup": 1.0},
                          {"threads": 2, "seconds": 0.6, "speedup": 1 / 0.6},
                          {"threads": 8, "seconds": 0.2, "speedup": 5.0}]
    assert targets(res)[-1]["measured"] == pytest.approx(1 / 0.6) and targets(res)[-1]["met"] is False
    # The median round's speed-up, not the ratio of the best times (here 2.0).
    res["thread_scaling"] = [{"threads": 1, "seconds": 1.0, "speedup": 1.0},
                          {"threads": 2, "seconds": 0.5, "speedup": 1.7}]
    assert targets(res)[-1]["measured"] == pytest.approx(1.7) and targets(res)[-1]["met"] is False
    res["thread_scaling"] = [{"threads": 1, "seconds": 1.0, "speedup": 1.0}]  # one core: nothing to compare
    assert targets(res)[-1]["met"] is None


def test_size_costs_are_compared_within_each_round():
    from shiftstack.bench.filter import _relative_costs, _size_rounds, _size_runs

    assert _size_runs([256, 512, 1024, 2048]) == {256: 10, 512: 4, 1024: 1, 2048: 1}
    assert _size_runs([64, 128]) == {64: 1, 128: 1}
    calls = {64: 0, 128: 0}

    def count(size):
        def run():
            calls[size] += 1
        return run

    rounds = _size_rounds({64: count(64), 128: count(128)}, 3)
    assert len(rounds) == 3 and calls == {64: 3, 128: 3}
    # The machine twice as slow in the second round: the same cost per pixel each round,
    # so both sizes read 1, though the best times alone would say nothing of the kind.
    rounds = [{100: 1.0, 200: 4.0}, {100: 2.0, 200: 8.0}, {100: 1.0, 200: 4.0}]
    assert _relative_costs(rounds) == pytest.approx({100: 1.0, 200: 1.0})
    # Size 200 costs 1.5x per pixel in every round: 0.8 and 1.2 of the mean.
    rounds = [{100: 1.0, 200: 6.0}, {100: 3.0, 200: 18.0}, {100: 1.0, 200: 6.0}]
    assert _relative_costs(rounds) == pytest.approx({100: 0.8, 200: 1.2})


def test_exr_layout_tells_a_lossy_compression_from_the_lossless_ones(tmp_path):
    """tools/perf/exr_layout.py compares every file read back, whole and in strips, with what
    it wrote: PXR24 rounds float32 to 24 bits and must not pass as lossless."""
    layout = _perf_tool("exr_layout")
    rng = np.random.default_rng(3)
    frame = {c: rng.random((70, 33), dtype=np.float32) * 7 for c in layout.CHANNELS}
    compressions = dict(layout.COMPRESSIONS, pxr24=OpenEXR.PXR24_COMPRESSION)
    rows = {r["compression"]: r for r in layout.measure(frame, tmp_path, 1, lambda _: None,
                                                           compressions)}
    assert rows.pop("pxr24")["lossless"] is False
    assert all(r["lossless"] for r in rows.values()) and set(rows) == set(layout.COMPRESSIONS)
    assert rows["none"]["bytes"] >= 70 * 33 * 4 * len(layout.CHANNELS)
    assert list(tmp_path.iterdir()) == []


def test_kernel_record_reads_what_its_tools_print():
    """The record parses the C loop's and the examples' lines (formats as their sources print
    them) and refuses output it cannot read instead of recording nothing."""
    rec = _perf_tool("kernel_record")
    loop = rec.parse_weight_loop("ticks of the time-stamp counter per 16 weights, best of 60 rounds\n"
                                 "  K = 16 pipelined 2 (the kernel's)              13.62\n"
                                 "  K = 4  a 32-row band, 1024 wide                28.32\n")
    assert loop["rows"] == [{"frames": 16, "variant": "pipelined 2 (the kernel's)", "ticks_per_16": 13.62},
                            {"frames": 4, "variant": "a 32-row band, 1024 wide", "ticks_per_16": 28.32}]
    ports = rec.parse_port_timings(
        "time-stamp counter 2.60 GHz, core clock 3.87 GHz (measured_clock_hz)\n"
        "zmm fma, latency (1 chain): 2.68 ticks per instruction, 3.99 core cycles\n"
        "zmm fma, throughput (12 chains): 0.33 ticks per instruction, 0.50 core cycles\n"
        "zmm sqrt, latency (1 chain): 3.28 ticks per instruction, 4.89 core cycles\n"
        "zmm sqrt, throughput (8 chains): 3.27 ticks per instruction, 4.87 core cycles\n")
    assert ports["tsc_ghz"] == 2.6 and ports["rows"]["zmm sqrt, latency (1 chain)"]["cycles"] == 4.89
    assert rec.parse_port_timings("no AVX-512F on this CPU: nothing to time\n") is None
    prep = rec.parse_adaptive_prepare("1920x1080, K = 16: seconds, best of 3\n"
                                      "threads   1: no crops 0.309, crops 0.216\n"
                                      "threads   2: no crops 0.155, crops 0.126\n")
    assert prep["width"] == 1920 and prep["rows"][1] == {"threads": 2, "whole_s": 0.155, "crops_s": 0.126}
    for parse in (rec.parse_weight_loop, rec.parse_port_timings, rec.parse_adaptive_prepare):
        with pytest.raises(RuntimeError, match="cannot read"):
            parse("error: something else\n")
    examples = REPO / "crates" / "shiftstack-core" / "examples"
    assert "ticks per instruction{cycles}" in (examples / "port_timings.rs").read_text()
    assert "no crops {whole:.3}, crops {part:.3}" in (examples / "adaptive_prepare.rs").read_text()
    assert '"  K = %-2d %-30s %6.2f\\n"' in (REPO / "tools" / "perf" / "weight_loop.c").read_text()
