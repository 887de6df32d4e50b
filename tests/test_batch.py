"""The Rust batch (SIMD lanes + rayon) against single-robot runs through ``twmr.sim.run``: every
row bit for bit, for several control laws and plants (both the vectorised lanes and the robots
run alone: Coulomb friction, modelled sensors, DC motors); and faster than a numpy batch of the
same model (a ratio in one process, generous margin)."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from twmr import scenario, sim

ROOT = Path(__file__).resolve().parent.parent

CASES = [
    ("s1", ["duration_s=2.0"]),
    ("s1", ["duration_s=2.0", "controller.mode=ismc", "controller.rho.rho0=0.3"]),
    (
        "s1",
        [
            "duration_s=2.0",
            "controller.mode=ismc",
            "controller.rho.rho0=0.3",
            "controller.switching=tanh",
            "controller.eps=0.05",
        ],
    ),
    (
        "s1",
        [
            "duration_s=2.0",
            "controller.mode=ismc",
            "controller.switching=super_twisting",
            "delay_ticks=2",
            "plant.slope_rad=0.02",
        ],
    ),
    ("s1", ["duration_s=2.0", "plant.initial_state=[0.0, 0.0, 0.9, 0.0]"]),  # falls
    ("s3", ["duration_s=2.0"]),  # Coulomb friction: run alone
    ("s6", ["duration_s=2.0"]),  # modelled sensors and DC motors: run alone
    ("s7", ["duration_s=2.0"]),  # + backlash and a force push
]


def _bits(v: float) -> int:
    return int(np.float64(v).view(np.int64))


@pytest.mark.parametrize("threads", [1, 2])
def test_every_row_equals_the_single_robot_run(threads: int) -> None:
    scs = [scenario.load(name, ov) for name, ov in CASES]
    # several copies so the lanes fill and mix with the robots run alone
    batch = scs * 3
    out = sim.run_batch(batch, threads=threads)
    vec = out["vectorised"]
    assert vec[:5].all() and not vec[5:8].any()
    for i, sc in enumerate(batch):
        tr = sim.run(sc)
        m = tr.metrics()
        assert _bits(out["max_abs_theta"][i]) == _bits(m["max_abs_theta_rad"]), i
        assert _bits(out["max_abs_u"][i]) == _bits(m["max_abs_u_nm"]), i
        assert _bits(out["u_total_variation"][i]) == _bits(m["u_total_variation_nm"]), i
        assert _bits(out["switching_frequency_hz"][i]) == _bits(m["switching_frequency_hz"]), i
        # the last tick of the full trace, bit for bit
        assert [_bits(v) for v in out["final_state"][i]] == [_bits(v) for v in tr.states[-1]], i
        assert [_bits(v) for v in out["final_x_ref"][i]] == [_bits(v) for v in tr.x_ref[-1]], i
        # mse from the trace's own position error (oracle: numpy's running mean)
        err = tr.x - tr.x_ref[:, 0]
        assert out["mse_position"][i] == pytest.approx(float(np.mean(err * err)), rel=1e-9), i
        assert int(out["faults"][i]) == int(tr.faults[-1]), i
        assert bool(out["fallen"][i]) == (tr.fallen_at_s is not None), i
    assert out["fallen"][4] and not out["fallen"][0]


def test_scalar_path_gives_the_same_rows() -> None:
    scs = [scenario.load(name, ov) for name, ov in CASES[:5]] * 2
    a = sim.run_batch(scs, threads=2)
    b = sim.run_batch(scs, threads=1, vectorise=False)
    assert a["vectorised"].all() and not b["vectorised"].any()
    for key in ("final_state", "max_abs_theta", "max_abs_u", "mse_position", "u_total_variation"):
        assert a[key].tobytes() == b[key].tobytes(), key


def test_bad_threads_refused() -> None:
    with pytest.raises(ValueError, match="threads"):
        sim.run_batch([scenario.load("s1")], threads=-1)


def test_batch_beats_numpy_by_a_margin() -> None:
    """1000 robots x 0.5 s of S1: the Rust batch on one thread against run.py's NumpyBatch (the
    same model, one core). The benchmark's goal is 3x; the test asks for 1.5x (shared VM)."""
    sys.path.insert(0, str(ROOT / "benches"))
    sys.path.insert(0, str(ROOT / "tests"))
    from run import NumpyBatch

    sc = scenario.load("s1", ["duration_s=0.5"])
    cfg = sc.config
    tilts = np.linspace(-0.2, 0.2, 1000)
    jsons = []
    for t in tilts:
        c = json.loads(sc.to_json())
        c["plant"]["initial_state"] = [0.0, 0.0, float(t), 0.0]
        jsons.append(json.dumps(c))
    from twmr import _core

    x0 = np.array([[0.0, 0.0, t, 0.0] for t in tilts])
    # a summary's final state is the state at the last tick, before its plant step
    ticks = round(cfg["duration_s"] / cfg["period_s"]) - 1

    def numpy_run() -> np.ndarray:
        nb = NumpyBatch(cfg, x0)
        for _ in range(ticks):
            nb.tick()
        return nb.X

    rust_ns, numpy_ns = [], []
    for _ in range(3):
        t0 = time.perf_counter_ns()
        out = _core.simulate_batch(jsons, 1)
        rust_ns.append(time.perf_counter_ns() - t0)
        t0 = time.perf_counter_ns()
        xn = numpy_run()
        numpy_ns.append(time.perf_counter_ns() - t0)
    # the same model: numpy's final states agree to rounding
    assert np.max(np.abs(xn.T - out["final_state"])) < 1e-9
    assert min(numpy_ns) / min(rust_ns) >= 1.5
