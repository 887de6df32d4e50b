"""Trace: exports, determinism, safety behaviour of a SIL run."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from twmr import sim


def test_csv_round_trip_is_exact(tmp_path: Path) -> None:
    tr = sim.run("s3", ["duration_s=0.5"])
    path = tr.to_csv(tmp_path / "t.csv")
    df = pd.read_csv(path)
    np.testing.assert_array_equal(df["theta_rad"].to_numpy(), tr.theta)
    np.testing.assert_array_equal(df["sigma"].to_numpy(), tr.sigma)
    frame = tr.to_pandas()
    assert frame.index.name == "time_s"
    np.testing.assert_array_equal(frame["u_nm"].to_numpy(), tr.u)


def test_same_seed_same_run_bit_for_bit() -> None:
    a = sim.run("s6", ["duration_s=3.0"])
    b = sim.run("s6", ["duration_s=3.0"])
    assert a.states.tobytes() == b.states.tobytes()
    assert a.estimates.tobytes() == b.estimates.tobytes()
    c = sim.run("s6", ["duration_s=3.0", "seed=7"])
    assert c.estimates.tobytes() != a.estimates.tobytes()


def test_modelled_sensors_estimate_the_state() -> None:
    tr = sim.run("s6", ["duration_s=5.0"])
    err = tr.estimates - tr.states
    # complementary filter: lean to a few milliradians, position to a few millimetres
    assert np.max(np.abs(err[1000:, 2])) < 0.01
    assert np.max(np.abs(err[1000:, 0])) < 0.01


def test_tilt_fault_latches_and_zeroes_the_duty() -> None:
    # a controller with the wrong sign cannot balance: the tilt limit trips and latches
    tr = sim.run(
        "s6", ["duration_s=3.0", "controller.gains=[10.0, 0.5, 35.0, 3.0]", "controller.mode=lqr"]
    )
    tripped = np.flatnonzero(tr.faults & 0x2)
    assert len(tripped) > 0
    k = tripped[0]
    assert np.abs(tr.theta[k]) > 0.79
    assert np.all(tr.faults[k:] & 0x2)
    assert np.all(tr.duty[k:] == 0.0)
    assert tr.fallen_at_s is not None


def test_metrics_report_chattering() -> None:
    sign = sim.run("s3", ["duration_s=3.0"]).metrics()
    smooth = sim.run("s3", ["duration_s=3.0", "controller.switching=tanh", "controller.eps=0.05"])
    m = smooth.metrics()
    assert m["u_total_variation_nm"] < 0.2 * sign["u_total_variation_nm"]
    assert sign["switching_frequency_hz"] > 100


def test_batch_sweep_equals_the_single_runs() -> None:
    """One Rust call over a sweep gives, run by run, what sim.run gives (a separate recorder
    path: summaries, not traces)."""
    base = sim.run("s1", ["duration_s=3.0"]).scenario
    tilts = [0.02, 0.06, 0.1]
    scs = sim.vary(base, "plant.initial_state", [[0.0, 0.0, t, 0.0] for t in tilts])
    assert [sc.config["plant"]["initial_state"][2] for sc in scs] == tilts
    out = sim.run_batch(scs)
    for i, sc in enumerate(scs):
        tr = sim.run(sc)
        np.testing.assert_array_equal(out["final_state"][i], tr.states[-1])
        assert out["max_abs_theta"][i] == np.max(np.abs(tr.theta))
        assert out["max_abs_u"][i] == np.max(np.abs(tr.u))
        assert not out["fallen"][i]
    # the sweep is not trivial: a bigger tilt needs a bigger torque
    assert out["max_abs_u"][0] < out["max_abs_u"][1] < out["max_abs_u"][2]


def test_an_exception_from_the_progress_callback_stops_the_rust_run() -> None:
    calls: list[tuple[int, int]] = []

    def progress(done: int, total: int) -> None:
        calls.append((done, total))
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        sim.run("s1", ["duration_s=100"], progress=progress)
    # the loop looked at Python after its first block of ticks and stopped there
    assert calls == [(4096, 100_000)]


def test_progress_counts_every_tick() -> None:
    calls: list[tuple[int, int]] = []
    tr = sim.run("s1", ["duration_s=10"], progress=lambda d, t: calls.append((d, t)))
    assert len(tr.time) == 10_000
    assert [d for d, _ in calls] == [4096, 8192, 10_000]
    assert {t for _, t in calls} == {10_000}


def test_decimated_metrics_equal_the_full_runs_numpy_metrics() -> None:
    full = sim.run("s3", ["duration_s=3"])
    kept = sim.run("s3", ["duration_s=3"], every=7)
    assert len(kept.time) == math.ceil(3000 / 7)
    oracle = full.metrics_from_arrays()  # numpy over every tick
    got = kept.metrics()
    assert set(got) == set(oracle)
    for k, v in oracle.items():
        assert got[k] == pytest.approx(v, rel=1e-12, abs=1e-15), k
    # and decimation really drops ticks: the numpy metrics of the kept ticks differ
    assert kept.metrics_from_arrays()["u_total_variation_nm"] != pytest.approx(
        oracle["u_total_variation_nm"], rel=1e-3
    )


def test_the_csv_is_written_in_blocks_with_the_same_bytes(tmp_path: Path) -> None:
    import csv

    tr = sim.run("s6", ["duration_s=0.1"])
    seen: list[tuple[int, int]] = []
    tr.to_csv(tmp_path / "a.csv", progress=lambda d, t: seen.append((d, t)), block_rows=7)
    assert seen[-1] == (100, 100) and len(seen) == math.ceil(100 / 7)
    # oracle: the csv module writing one row at a time
    cols = tr.columns()
    with (tmp_path / "b.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(list(cols))
        for i in range(len(tr.time)):
            w.writerow(
                [repr(float(a[i])) if a.dtype.kind == "f" else int(a[i]) for a in cols.values()]
            )
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()


def test_the_fall_time_is_exact_when_ticks_are_dropped() -> None:
    bad = ["duration_s=3.0", "controller.gains=[10.0, 0.5, 35.0, 3.0]", "controller.mode=lqr"]
    full = sim.run("s6", bad)
    assert full.fallen_at_s is not None
    kept = sim.run("s6", bad, every=1000)
    assert len(kept.time) == 3
    assert kept.fallen_at_s == full.fallen_at_s
    assert full.fallen_at_s not in kept.time  # it fell between two kept ticks


@pytest.mark.parametrize("every", [0, -1, 1.5, True])
def test_every_must_be_a_positive_integer(every: object) -> None:
    with pytest.raises(ValueError, match="every"):
        sim.run("s1", ["duration_s=0.1"], every=every)  # type: ignore[arg-type]
