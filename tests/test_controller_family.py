"""The controller family (lqr, ismc, sta, smc, fuzzy): the Rust laws against the independent
pure-Python oracle (tests/oracle/sil_oracle.py) to 1e-12, their closed forms, their
configuration errors, and the SIL acceptance of issue 8 part A.

Oracles: the oracle's own writing of docs/ALGORITHMS.md sections 3.1-3.2, numpy eigenvalues of
the linear model, and the fuzzy table's linear region worked out by hand."""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from oracle import sil_oracle
from twmr import _core, controllers, defaults, design, metrics, scenario, sim
from twmr.scenario import ScenarioError

MODEL = design.RobotModel()
CORE = json.loads(_core.core_defaults())


def _model_json(model: design.RobotModel) -> str:
    return json.dumps({k: getattr(model, k) for k in model.field_names()})


def _config(mode: str, smc: dict | None = None, fuzzy: dict | None = None) -> dict:
    cfg = {
        "mode": mode,
        "gains": [-7.0711, -9.6708, -27.0228, -2.8418],
        "s": [0.0, 0.0, 0.0, 1.0],
        "rho": {"rho0": 0.0, "rho_x2": 0.0, "rho_x4": 0.0},
        "switching": "sign",
        "eps": 0.01,
    }
    if smc is not None:
        cfg["smc"] = smc
    if fuzzy is not None:
        cfg["fuzzy"] = fuzzy
    return cfg


finite = st.floats(-2.0, 2.0, allow_nan=False)
big = st.floats(-20.0, 20.0, allow_nan=False)
vec4 = st.tuples(finite, finite, finite, finite)
state = st.tuples(finite, finite, st.one_of(finite, big), st.one_of(finite, big))


@settings(max_examples=200, deadline=None)
@given(
    surface=st.sampled_from(
        [
            tuple(CORE["controller"]["smc"]["surface"]),
            (0.0, 0.0, 0.0, 1.0),
            (1.0, 2.0, 30.0, 3.0),
            (-3.0, 0.5, -10.0, 0.2),
        ]
    ),
    eta=st.floats(0.0, 50.0),
    kappa=st.floats(0.0, 50.0),
    phi=st.floats(1e-3, 5.0),
    xs=st.lists(st.tuples(state, vec4, st.floats(-1, 1)), min_size=1, max_size=10),
)
def test_rust_smc_step_equals_oracle(surface, eta, kappa, phi, xs) -> None:
    """Acceptance: the conventional SMC step against the oracle, to 1e-12."""
    smc = {"surface": list(surface), "eta": eta, "kappa": kappa, "boundary_layer": phi}
    rust = _core.Controller(json.dumps(_config("smc", smc=smc)), _model_json(MODEL), 0.001)
    py = sil_oracle.OracleController.from_model(
        MODEL,
        0.001,
        [-7.0711, -9.6708, -27.0228, -2.8418],
        [0, 0, 0, 1.0],
        "smc",
        smc=sil_oracle.SmcParams(surface, eta, kappa, phi),
    )
    for x, r, gamma_c in xs:
        a = rust.step(x, r, gamma_c)
        b = py.step(x, r, gamma_c)
        for va, vb in zip(a, b, strict=True):
            assert abs(va - vb) <= 1e-12 * max(1.0, abs(vb)), (a, b)


@settings(max_examples=200, deadline=None)
@given(
    scales=st.tuples(st.floats(0.01, 1.0), st.floats(0.05, 10.0), st.floats(0.0, 10.0)),
    outer=st.tuples(st.floats(-20, 20), st.floats(-20, 20)),
    xs=st.lists(st.tuples(state, vec4, st.floats(-1, 1)), min_size=1, max_size=10),
)
def test_rust_fuzzy_step_equals_oracle(scales, outer, xs) -> None:
    """Acceptance: the fuzzy PD step against the oracle, to 1e-12 (inside and outside the
    universe, so the clamp and every rule of the table are reached)."""
    fz = {
        "theta_scale_rad": scales[0],
        "rate_scale_radps": scales[1],
        "torque_scale_nm": scales[2],
        "position_gain": outer[0],
        "velocity_gain": outer[1],
    }
    rust = _core.Controller(json.dumps(_config("fuzzy", fuzzy=fz)), _model_json(MODEL), 0.005)
    py = sil_oracle.OracleController.from_model(
        MODEL,
        0.005,
        [0.0] * 4,
        [0, 0, 0, 1.0],
        "fuzzy",
        fuzzy=sil_oracle.FuzzyParams(**fz),
    )
    for x, r, gamma_c in xs:
        a = rust.step(x, r, gamma_c)
        b = py.step(x, r, gamma_c)
        for va, vb in zip(a, b, strict=True):
            assert abs(va - vb) <= 1e-12 * max(1.0, abs(vb)), (a, b)


def test_fuzzy_surface_closed_forms() -> None:
    """The rule table's linear region (|E|, |DE| <= 1/2: F = E + DE, because triangles of a
    partition of unity reproduce linear functions), its saturation at +-1, its oddness; and
    the core defaults give the paper's LQR slopes -k3, -k4 there."""
    rng = np.random.default_rng(5)
    for e, de in rng.uniform(-0.5, 0.5, size=(50, 2)):
        assert sil_oracle.fuzzy_pd(e, de) == pytest.approx(e + de, abs=1e-15)
    for e, de in rng.uniform(-3, 3, size=(50, 2)):
        assert sil_oracle.fuzzy_pd(-e, -de) == pytest.approx(-sil_oracle.fuzzy_pd(e, de), abs=1e-15)
    assert sil_oracle.fuzzy_pd(1.0, 1.0) == 1.0 and sil_oracle.fuzzy_pd(5.0, 0.5) == 1.0
    assert sil_oracle.fuzzy_pd(1.0, -1.0) == 0.0  # rule "PB and NB -> ZE"
    fz = defaults.section("controller")["fuzzy"]
    k = CORE["controller"]["gains"]
    assert fz["torque_scale_nm"] / fz["theta_scale_rad"] == pytest.approx(-k[2], rel=1e-12)
    assert fz["torque_scale_nm"] / fz["rate_scale_radps"] == pytest.approx(-k[3], rel=1e-12)
    assert (fz["position_gain"], fz["velocity_gain"]) == (k[0], k[1])
    # so near the upright the Rust fuzzy law is the paper's LQR law
    rust = _core.Controller(json.dumps(_config("fuzzy")), _model_json(MODEL), 0.001)
    x = (0.02, -0.05, 0.01, 0.1)
    u, u0, u1, sigma = rust.step(x)
    assert u == pytest.approx(-float(np.dot(k, x)), rel=1e-12)
    assert sigma == 0.0


@pytest.mark.parametrize(
    "poles",
    [design.SMC_SURFACE_POLES, [-1.0, -2.0, -20.0], [[-1.5, 2.0], -8.0]],
)
def test_smc_surface_places_the_sliding_poles(poles) -> None:
    """Inside the boundary layer the SMC is the state feedback of design.smc_linear_gains; its
    closed loop on the linear model (numpy eigenvalues) has the three surface poles and the
    reaching pole -(kappa + eta/phi). And c^T g0 = g0[3] (the normalisation)."""
    c = design.smc_surface(MODEL, poles)
    a0, g0 = design.linearize(MODEL)
    assert float(c @ g0) == pytest.approx(g0[3], rel=1e-12)
    k = design.smc_linear_gains(MODEL, c, eta=6.0, kappa=4.0, boundary_layer=0.5)
    got = np.sort_complex(np.linalg.eigvals(a0 - np.outer(g0, k)))
    want = np.sort_complex(np.array([*design.poles_from_spec(poles, 3), -16.0 + 0j]))
    np.testing.assert_allclose(got, want, atol=1e-7)
    # and the Rust step inside the layer is -K^T e
    smc = {"surface": list(c), "eta": 6.0, "kappa": 4.0, "boundary_layer": 0.5}
    rust = _core.Controller(json.dumps(_config("smc", smc=smc)), _model_json(MODEL), 0.001)
    e = np.array([0.001, -0.002, 0.0005, 0.001])
    assert abs(float(c @ e)) < 0.5
    assert rust.step(tuple(e))[0] == pytest.approx(-float(k @ e), rel=1e-12)


def test_core_default_smc_surface_is_the_design_of_the_default_poles() -> None:
    got = CORE["controller"]["smc"]["surface"]
    np.testing.assert_allclose(got, design.smc_surface(MODEL), rtol=1e-12, atol=0)
    assert CORE["controller"]["smc"]["boundary_layer"] > 0


def test_scenario_resolves_the_new_modes_with_core_defaults() -> None:
    sc = scenario.load("s1", ["controller.mode=smc"])
    c = sc.config["controller"]
    assert c["mode"] == "smc"
    for k in ("eta", "kappa", "boundary_layer"):
        assert c["smc"][k] == CORE["controller"]["smc"][k]
    # the surface is designed for the scenario's model (the default model here)
    np.testing.assert_allclose(c["smc"]["surface"], CORE["controller"]["smc"]["surface"], 1e-12)
    assert sc.design["smc_poles"][0].real < 0
    assert (
        scenario.load("s1", ["controller.mode=fuzzy"]).config["controller"]["fuzzy"]
        == (CORE["controller"]["fuzzy"])
    )
    # another designer's model gets its own surface
    other = scenario.load("s1", ["controller.mode=smc", "model.com_height_m=0.2"])
    want = design.smc_surface(design.RobotModel(com_height_m=0.2))
    np.testing.assert_allclose(other.config["controller"]["smc"]["surface"], want, rtol=1e-12)
    given = scenario.load("s1", ["controller.smc.surface=[1.0, 2.0, 30.0, 3.0]"])
    assert given.config["controller"]["smc"]["surface"] == [1.0, 2.0, 30.0, 3.0]


@pytest.mark.parametrize(
    ("override", "key", "says"),
    [
        ("controller.mode=pid", "controller.mode", '"lqr", "ismc", "smc", "fuzzy"'),
        ("controller.smc.boundary_layer=0.0", "controller.smc.boundary_layer", "> 0"),
        ("controller.smc.eta=-1.0", "controller.smc.eta", ">= 0"),
        ("controller.fuzzy.theta_scale_rad=-0.1", "controller.fuzzy.theta_scale_rad", "> 0"),
        ("controller.fuzzy.torque_scale_nm=-2.0", "controller.fuzzy.torque_scale_nm", "got -2"),
        ("controller.smc.bogus=1.0", "controller.smc.bogus", "allowed: boundary_layer"),
        ("controller.smc.surface_poles=[-1.0, 2.0, -3.0]", "", "negative real parts"),
        ("controller.smc.surface_poles=[-1.0, -3.0]", "", "3 poles"),
    ],
)
def test_bad_smc_and_fuzzy_settings_name_the_field(override: str, key: str, says: str) -> None:
    with pytest.raises(ScenarioError) as info:
        scenario.load("s1", ["controller.mode=smc", override])
    text = str(info.value)
    assert says in text, text
    assert (key or override.split("=")[0]) in text or override in text, text


def test_a_surface_blind_to_the_input_is_refused() -> None:
    # c = [1, 0, 0, 0]: c^T g0 = g0[0] = 0, no equivalent control exists
    with pytest.raises(ScenarioError, match="smc.surface.*c\\^T g0 = 0"):
        scenario.load("s1", ["controller.mode=smc", "controller.smc.surface=[1.0, 0, 0, 0]"])
    # the same surface is fine for a mode that does not use it
    scenario.load("s1", ["controller.smc.surface=[1.0, 0, 0, 0]"])
    bad = _config("smc", smc={"surface": [1.0, 0, 0, 0]})
    with pytest.raises(_core.ConfigError):
        _core.Controller(json.dumps(bad), _model_json(MODEL), 0.001)


@pytest.mark.parametrize("mode", ["smc", "fuzzy"])
def test_rust_sil_follows_the_oracle_closed_loop(mode: str) -> None:
    """S1 (ideal actuator and sensors, no friction) for 3 s under the new laws: the Rust SIL and
    the oracle's controller and plant agree to 1e-9."""
    sc = scenario.load("s1", [f"controller.mode={mode}", "duration_s=3.0"])
    cfg = sc.config
    rust = _core.simulate(sc.to_json())
    py = sil_oracle.simulate_closed_loop(
        sil_oracle.OracleController.from_config(cfg),
        sil_oracle.PlantParams.from_config(cfg),
        cfg["plant"]["initial_state"],
        cfg["period_s"],
        cfg["substeps"],
        len(rust["time"]),
    )
    assert np.max(np.abs(rust["states"] - np.array(py["states"]))) < 1e-9
    assert np.max(np.abs(rust["u"] - np.array(py["u"]))) < 1e-9
    assert np.max(np.abs(rust["sigma"] - np.array(py["sigma"]))) < 1e-9
    assert np.ptp(np.array(py["states"])[:, 2]) > 0.05  # it moved


def test_sim_controller_flag_offers_the_family() -> None:
    from twmr import cli

    sim_parser = next(
        a.choices["sim"]
        for a in cli.build_parser()._actions
        if getattr(a, "choices", None) and "sim" in a.choices
    )
    flag = next(a for a in sim_parser._actions if a.dest == "controller")
    assert tuple(flag.choices) == controllers.CONTROLLERS


def test_controller_names_select_the_laws() -> None:
    s3st = scenario.load("s3st")
    ismc = controllers.select("ismc", s3st).config["controller"]
    assert (ismc["mode"], ismc["switching"]) == ("ismc", "sign")
    sta = controllers.select("sta", scenario.load("s3")).config["controller"]
    assert (sta["mode"], sta["switching"]) == ("ismc", "super_twisting")
    tanh = scenario.load("s3", ["controller.switching=tanh"])
    assert controllers.select("ismc", tanh).config["controller"]["switching"] == "tanh"
    for name in ("lqr", "smc", "fuzzy"):
        assert controllers.select(name, s3st).config["controller"]["mode"] == name
    with pytest.raises(controllers.ControllerNameError, match="allowed: lqr, ismc, sta"):
        controllers.parse_names("lqr,pid")
    with pytest.raises(controllers.ControllerNameError, match="twice"):
        controllers.parse_names("lqr,lqr")
    assert controllers.parse_names(" lqr, sta ") == ["lqr", "sta"]


# ---------------------------------------------------------------------------------------
# acceptance in SIL (issue 8 part A, item 2)


def _balances(tr: sim.Trace, tail_s: float = 2.0) -> None:
    """Never falls, no latched fault, and over the last ``tail_s`` the body is upright
    (|theta| < 0.02 rad) within 0.1 m of the reference."""
    assert tr.fallen_at_s is None
    assert int(tr.faults[-1]) == 0
    tail = tr.window(tr.time[-1] - tail_s)
    assert np.max(np.abs(tr.theta[tail])) < 0.02
    assert np.max(np.abs(tr.x[tail] - tr.x_ref[tail, 0])) < 0.1


@pytest.mark.parametrize("name", controllers.CONTROLLERS)
def test_each_controller_balances_s1(name: str) -> None:
    tr = sim.run(controllers.select(name, scenario.load("s1")))
    _balances(tr)
    # S1 regulates to the origin: after 8 s every state is small
    assert np.max(np.abs(tr.states[tr.window(8.0)])) < 5e-3


@pytest.mark.parametrize("name", controllers.CONTROLLERS)
def test_each_controller_balances_s7_and_recovers_the_push(name: str) -> None:
    tr = sim.run(controllers.select(name, scenario.load("s7")))
    _balances(tr)
    # the push (t = 18 s) really moved the robot, and it came back
    assert np.max(np.abs(tr.x[tr.window(18.0, 22.0)])) > 0.05
    assert np.max(np.abs(tr.theta[tr.window(18.0)])) < 0.2


def test_ismc_rejects_the_matched_friction_lqr_does_not() -> None:
    """S3's plant (joint friction, the matched uncertainty): ISMC holds |x1| < 1 mm after the
    transient, LQR alone on the same plant keeps a limit cycle of centimetres (as S2 shows
    with the ground friction too: tests/test_paper_scenarios.py covers S2 and S3 each)."""
    base = scenario.load("s3", ["duration_s=30.0"])
    ismc = sim.run(controllers.select("ismc", base))
    lqr = sim.run(controllers.select("lqr", base))
    assert np.max(np.abs(ismc.x[ismc.window(10.0)])) < 1e-3
    assert np.max(np.abs(lqr.x[lqr.window(10.0)])) > 1e-2


def test_super_twisting_cuts_the_chattering_index_of_sign_ismc() -> None:
    """Acceptance: super-twisting lowers the chattering index (metrics.chattering_index: total
    variation of u per second, and sign changes of du per second) of sign-ISMC by at least 5x,
    and keeps S3's |x1| < 1 mm."""
    base = scenario.load("s3")
    sign = sim.run(controllers.select("ismc", base))
    sta = sim.run(controllers.select("sta", base))
    assert sign.scenario.config["controller"]["switching"] == "sign"
    ci_sign = metrics.chattering_index(sign.time, sign.u)
    ci_sta = metrics.chattering_index(sta.time, sta.u)
    # the index by hand, on the trace
    duration = sign.time[-1] - sign.time[0]
    assert ci_sign.total_variation_per_s == pytest.approx(
        sum(abs(b - a) for a, b in zip(sign.u[:-1], sign.u[1:], strict=True)) / duration, rel=1e-9
    )
    assert ci_sign.total_variation_per_s >= 5.0 * ci_sta.total_variation_per_s
    assert ci_sign.switching_frequency_hz >= 5.0 * ci_sta.switching_frequency_hz
    assert np.max(np.abs(sta.x[sta.window(10.0)])) < 1e-3


def test_chattering_index_closed_forms() -> None:
    """A square wave of amplitude A at f Hz sampled finely: total variation 4 A f per second
    (two jumps of 2A per period) and du turns around 2 f times per second; a ramp has no
    turn-around."""
    t = np.arange(0, 2.0, 1e-4)
    amp, freq = 0.3, 25.0
    u = amp * np.sign(np.sin(2 * math.pi * freq * t + 0.1))
    ci = metrics.chattering_index(t, u)
    assert ci.total_variation_per_s == pytest.approx(4 * amp * freq, rel=0.02)
    assert ci.switching_frequency_hz == pytest.approx(2 * freq, rel=0.02)
    ramp = metrics.chattering_index(t, 2.0 * t)
    assert ramp.switching_frequency_hz == 0.0
    assert ramp.total_variation_per_s == pytest.approx(2.0, rel=1e-9)


def test_twmr_sim_runs_each_new_law_and_says_which(capsys) -> None:
    from twmr import cli

    assert cli.main(["sim", "s1", "--controller", "smc", "--set", "duration_s=2"]) == 0
    out = capsys.readouterr().out
    assert "controller smc  surface c = " in out
    # the linear-region poles printed are the surface's and the reaching pole -(15 + 15/1)
    assert "-30, -28.8, -0.8-0.77j, -0.8+0.77j" in out
    assert cli.main(["sim", "s1", "--controller", "fuzzy", "--set", "duration_s=2"]) == 0
    assert "stand-in for the paper's FTPC" in capsys.readouterr().out
    with pytest.raises((SystemExit, argparse.ArgumentError), match="pid|2"):
        cli.main(["sim", "s1", "--controller", "pid"])
