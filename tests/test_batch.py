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
from twmr import _core, scenario, sim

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


def _set(cfg: dict, key: str, value: float) -> None:
    """Set a dotted key with ``[i]`` indices in a plain JSON dict (the oracle of the override
    path's own table of keys)."""
    *path, last = key.split(".")
    node = cfg
    for part in path:
        node = node[part]
    if "[" in last:
        name, idx = last[:-1].split("[")
        node[name][int(idx)] = value
    else:
        node[last] = value


@pytest.mark.parametrize("threads", [1, 2])
def test_overrides_equal_the_json_batch_and_the_single_run(threads: int) -> None:
    base = scenario.load(
        "s1", ["duration_s=0.5", "controller.mode=ismc", "controller.rho.rho0=0.3"]
    )
    n = 37
    overrides = {
        "plant.initial_state[2]": np.linspace(-0.3, 0.3, n),
        "plant.params.body_mass_kg": 1.6 * (1.0 + 0.02 * (np.arange(n) % 5)),
        "controller.gains[2]": base.config["controller"]["gains"][2]
        * np.where(np.arange(n) % 3 == 1, 1.05, 1.0),
        "duration_s": np.where(np.arange(n) % 4 == 0, 0.3, 0.5),
        # Coulomb friction on a few: they run alone
        "plant.friction.joint_coulomb_nm": np.where(np.arange(n) % 10 == 3, 0.02, 0.0),
    }
    jsons = []
    for i in range(n):
        c = json.loads(base.to_json())
        for k, v in overrides.items():
            _set(c, k, float(v[i]))
        jsons.append(json.dumps(c))
    want = _core.simulate_batch(jsons, 1)
    got = sim.run_batch_overrides(base, overrides, threads=threads)
    assert set(got) == set(want)
    for k in want:
        assert got[k].tobytes() == want[k].tobytes(), k
    assert int((~got["vectorised"]).sum()) == 4
    assert got["ticks"][0] == 300 and got["ticks"][1] == 500
    # and row 0 (the base's mass and gains) against the single-robot run of the TOML
    sc = base.with_overrides(["duration_s=0.3", "plant.initial_state=[0.0, 0.0, -0.3, 0.0]"])
    tr = sim.run(sc)
    assert [_bits(v) for v in got["final_state"][0]] == [_bits(v) for v in tr.states[-1]]


def test_overrides_refuse_what_they_cannot_set() -> None:
    base = scenario.load("s1", ["duration_s=0.1"])
    with pytest.raises(_core.ConfigError, match=r"plant\.initial_state\[2\]"):
        sim.run_batch_overrides(base, {"plant.initial_state": [0.1, 0.2]})
    with pytest.raises(_core.ConfigError, match="same length"):
        sim.run_batch_overrides(
            base, {"plant.initial_state[2]": [0.1, 0.2], "controller.eps": [0.1]}
        )
    with pytest.raises(_core.ConfigError, match="at least one key"):
        sim.run_batch_overrides(base, {})
    with pytest.raises(_core.ConfigError, match="finite") as e:
        sim.run_batch_overrides(base, {"plant.initial_state[2]": [0.1, float("nan")]})
    assert e.value.args[0] == "[1].plant.initial_state[2]"
    with pytest.raises(_core.ConfigError) as e:
        sim.run_batch_overrides(base, {"plant.fall_angle_rad": [1.0, 1.2, -1.0]})
    assert e.value.args[0] == "[2].plant.fall_angle_rad"
    vals = np.zeros((2, 2))
    with pytest.raises(_core.ConfigError, match="twice"):
        _core.simulate_batch_overrides(
            base.to_json(), ["controller.eps", "controller.eps"], vals, 1
        )
    with pytest.raises(_core.ConfigError, match="one column per key"):
        _core.simulate_batch_overrides(base.to_json(), ["controller.eps"], vals, 1)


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
