"""twmr.design: discrete LQR at the loop rate (against python-control's dlqr), pole placement
(against scipy.signal.place_poles and the closed-loop eigenvalues) and the sampled loop's
margins (against closed forms: the loop at its crossings, the closed-loop eigenvalues at the
gain margin, and the delayed closed loop at the delay margin in ticks)."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest
import scipy.linalg
import scipy.signal
from twmr import cli, design

MODEL = design.RobotModel()
PAPER_Q = (50.0, 0.1, 500.0, 1.0)


def _zoh(model: design.RobotModel, period_s: float) -> tuple[np.ndarray, np.ndarray]:
    """python-control's own ZOH discretisation (independent of design.discretize)."""
    a0, g0 = design.linearize(model)
    sysd = control.c2d(control.ss(a0, g0[:, None], np.eye(4), 0), period_s, method="zoh")
    return np.asarray(sysd.A), np.asarray(sysd.B)


@pytest.mark.parametrize("period_s", [0.001, 0.005, 0.02])
@pytest.mark.parametrize(
    ("model", "q", "r"),
    [
        (MODEL, PAPER_Q, 1.0),
        (design.RobotModel(body_mass_kg=2.0, com_height_m=0.18), (10.0, 1.0, 100.0, 0.5), 0.3),
    ],
)
def test_dlqr_agrees_with_python_control(model, q, r, period_s: float) -> None:
    """Acceptance: discrete LQR agrees with python-control's dlqr to 1e-9."""
    phi, gamma = _zoh(model, period_s)
    k_ref, s_ref, e_ref = control.dlqr(phi, gamma, np.diag(q), r)
    got = design.dlqr(model, q, r, period_s)
    np.testing.assert_allclose(got.gains, np.ravel(k_ref), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(got.riccati, s_ref, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(np.sort_complex(got.poles), np.sort_complex(e_ref), atol=1e-9)
    assert np.all(np.abs(got.poles) < 1.0)


def test_dlqr_tends_to_the_continuous_lqr_at_fast_rates() -> None:
    k_c = design.lqr(MODEL, PAPER_Q, 1.0).gains
    k_d = design.dlqr(MODEL, np.array(PAPER_Q) * 1e-5, 1e-5, 1e-5).gains
    np.testing.assert_allclose(k_d, k_c, rtol=2e-3)


def test_dlqr_refuses_bad_inputs() -> None:
    with pytest.raises(design.DesignError, match="period_s"):
        design.dlqr(MODEL, PAPER_Q, 1.0, 0.0)
    with pytest.raises(design.DesignError, match="r must be"):
        design.dlqr(MODEL, PAPER_Q, -1.0, 0.001)


@pytest.mark.parametrize(
    "poles", [[-1.0, -2.0, -3.0, -4.0], [[-0.8, 0.77], [-28.8, 5.98]], [-5.0, [-2.0, 1.0], -9.0]]
)
def test_place_puts_the_poles_where_asked(poles) -> None:
    a0, g0 = design.linearize(MODEL)
    k = design.place(MODEL, poles)
    want = np.sort_complex(np.array(design.poles_from_spec(poles, 4)))
    np.testing.assert_allclose(
        np.sort_complex(np.linalg.eigvals(a0 - np.outer(g0, k))), want, atol=1e-8
    )
    ref = scipy.signal.place_poles(a0, g0[:, None], want).gain_matrix.ravel()
    np.testing.assert_allclose(k, ref, rtol=1e-8, atol=1e-8)


def test_place_refuses_a_wrong_count() -> None:
    with pytest.raises(design.DesignError, match="4 poles"):
        design.place(MODEL, [-1.0, -2.0, -3.0])


def _delayed_spectral_radius(phi, gamma, k, ticks: int) -> float:
    """Closed loop u_k = -k^T x_{k - ticks}: the state augmented with the delayed commands."""
    n = 4 + ticks
    m = np.zeros((n, n))
    m[:4, :4] = phi
    if ticks == 0:
        m[:4, :4] -= np.outer(gamma, k)
    else:
        m[:4, n - 1] = gamma
        m[4, :4] = -k
        for i in range(1, ticks):
            m[4 + i, 4 + i - 1] = 1.0
    return float(np.max(np.abs(np.linalg.eigvals(m))))


@pytest.mark.parametrize("period_s", [0.001, 0.005, 0.01])
def test_margins_against_closed_forms(period_s: float) -> None:
    k = design.lqr(MODEL, PAPER_Q, 1.0).gains
    mg = design.margins(MODEL, k, period_s)
    a0, g0 = design.linearize(MODEL)
    phi, gamma_col = _zoh(MODEL, period_s)
    gamma = gamma_col.ravel()

    def loop(w: float) -> complex:
        z = np.exp(1j * w * period_s)
        return complex(k @ np.linalg.solve(z * np.eye(4) - phi, gamma))

    # gain crossover: |L| = 1 there, and the phase margin is the angle from -180 deg
    wc = mg.gain_crossover_radps
    assert abs(loop(wc)) == pytest.approx(1.0, abs=1e-9)
    assert mg.phase_margin_deg == pytest.approx(
        math.degrees(np.angle(loop(wc))) % 360.0 - 180.0, abs=1e-6
    )
    assert 0.0 < mg.phase_margin_deg < 180.0
    # gain margin: the closed loop with the gains scaled by it has a pole on the unit circle
    # at the phase-crossover frequency
    assert len(mg.gain_margins) >= 1
    for gm, w in zip(mg.gain_margins, mg.phase_crossovers_radps, strict=True):
        eig = np.linalg.eigvals(phi - np.outer(gamma, gm * k))
        nearest = eig[np.argmin(np.abs(np.abs(eig) - 1.0))]
        assert abs(nearest) == pytest.approx(1.0, abs=1e-8)
        assert abs(np.angle(nearest)) == pytest.approx(w * period_s, rel=1e-6)
    # the margin reported is the one closest to 1 in log scale (python-control's choice)
    assert mg.gain_margin == min(mg.gain_margins, key=lambda g: abs(math.log(g)))
    # the stable range of gain factors: its ends are where the closed loop's spectral radius
    # crosses 1, and the loop is stable in between; the pendulum is open-loop unstable, so
    # there is a lower end, and the upper end of a sampled loop lies at the Nyquist frequency
    # (a pole reaches z = -1)
    low, high = mg.stable_gain_range
    assert 0.0 < low < 1.0 < high < math.inf
    assert mg.phase_crossovers_radps[-1] == pytest.approx(math.pi / period_s, rel=1e-12)

    def radius(factor: float) -> float:
        return float(np.max(np.abs(np.linalg.eigvals(phi - np.outer(gamma, factor * k)))))

    assert radius(0.99 * low) > 1.0 > radius(1.01 * low)
    assert radius(0.99 * high) < 1.0 < radius(1.01 * high)
    assert all(radius(f) < 1.0 for f in np.geomspace(1.01 * low, 0.99 * high, 25))
    # delay margin: the phase margin spent at the crossover frequency
    assert mg.delay_margin_s == pytest.approx(math.radians(mg.phase_margin_deg) / wc, rel=1e-9)
    # in whole ticks: stable with that many ticks of extra delay, unstable with one more
    d = mg.delay_margin_ticks
    assert d == math.ceil(mg.delay_margin_s / period_s) - 1
    assert _delayed_spectral_radius(phi, gamma, k, d) < 1.0
    assert _delayed_spectral_radius(phi, gamma, k, d + 1) > 1.0


def _cli(capsys, *argv: str) -> tuple[int, str, str]:
    code = cli.main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def test_design_cli_dlqr_place_margins(capsys) -> None:
    code, out, err = _cli(capsys, "design", "dlqr", "--period-s", "0.005")
    assert code == 0, err
    k = design.dlqr(MODEL, PAPER_Q, 1.0, 0.005).gains
    phi, gamma = _zoh(MODEL, 0.005)
    k_ref = np.ravel(control.dlqr(phi, gamma, np.diag(PAPER_Q), 1.0)[0])
    np.testing.assert_allclose(k, k_ref, rtol=1e-9)
    assert f"{k_ref[0]:.4f}" in out and f"{k_ref[2]:.4f}" in out
    code, out, err = _cli(capsys, "design", "place", "--poles", "-1,-2,-3,-4")
    assert code == 0, err
    ref = scipy.signal.place_poles(
        *design.linearize(MODEL)[:1], design.linearize(MODEL)[1][:, None], [-1, -2, -3, -4]
    ).gain_matrix.ravel()
    assert f"{ref[2]:.4f}" in out
    code, out, err = _cli(capsys, "design", "margins", "--period-s", "0.001")
    assert code == 0, err
    mg = design.margins(MODEL, design.lqr(MODEL, PAPER_Q, 1.0).gains, 0.001)
    assert f"{mg.phase_margin_deg:.2f} deg" in out
    assert f"{mg.delay_margin_ticks} ticks" in out
    code, _, err = _cli(capsys, "design", "place", "--poles", "-1,-2")
    assert code == 2 and "4 poles" in err
    code, _, err = _cli(capsys, "design", "margins", "--gains", "1,2,3")
    assert code == 2 and "gains" in err


def test_margins_say_when_the_nominal_loop_is_unstable(capsys) -> None:
    """The paper's experimental gains of S6/S7, k = [-10, -0.5, -35, -3], leave the nominal
    loop of the paper's model with a slowly growing oscillation (oracle: the eigenvalues of
    A - G k^T from scipy/numpy, and of the ZOH loop from python-control's c2d). Margins of such
    a loop mean nothing: ``stable`` is false, the range is nan, and the command says so with
    the poles and exits 2, where it used to report a gain range of 0x to 17.7x."""
    k = np.array([-10.0, -0.5, -35.0, -3.0])
    a0, g0 = design.linearize(MODEL)
    s_poles = np.linalg.eigvals(a0 - np.outer(g0, k))
    assert max(s_poles.real) > 0.02  # the oracle: an unstable pair near +0.024 +- 1.1j 1/s
    sysd = control.c2d(control.ss(a0, g0[:, None], np.eye(4), np.zeros((4, 1))), 0.001)
    z_ref = np.linalg.eigvals(np.asarray(sysd.A) - np.asarray(sysd.B) @ k[None, :])
    mg = design.margins(MODEL, k, 0.001)
    assert not mg.stable
    assert mg.closed_loop_radius == pytest.approx(max(abs(z_ref)), abs=1e-12)
    assert all(math.isnan(v) for v in mg.stable_gain_range)
    (growth,) = {round(z.real, 9) for z in mg.unstable_poles_s}
    want = max(np.log(z_ref[abs(z_ref) >= 1.0]).real) / 0.001
    assert growth == pytest.approx(want, rel=1e-6)
    # the sampled loop's growth is the continuous loop's, up to the hold's effect at 1 kHz
    assert growth == pytest.approx(max(s_poles.real), rel=1e-3)
    code, _, err = _cli(capsys, "design", "margins", "--gains", "-10,-0.5,-35,-3")
    assert code == 2
    assert "unstable" in err and f"{mg.closed_loop_radius:.8f}" in err and "no margins" in err
    # the same, as the scenario that runs them
    code, _, err = _cli(capsys, "design", "margins", "s7")
    assert code == 2 and "S7 (ismc)" in err and "unstable" in err
    # stable gains are stable, and their range contains 1
    good = design.margins(MODEL, design.lqr(MODEL, PAPER_Q, 1.0).gains, 0.001)
    assert good.stable and good.closed_loop_radius < 1.0
    low, high = good.stable_gain_range
    assert low < 1.0 < high


def test_margins_of_a_scenario_take_its_gains_period_and_design_model(capsys) -> None:
    """``twmr design margins SCENARIO`` analyses what the scenario runs: S1's resolved gains
    at its period on its design model, with ``--set`` applied; it refuses the loop options
    beside a scenario, ``--set`` without one, and a controller without state feedback."""
    from twmr import scenario

    sc = scenario.load("s1", ["period_s=0.005", "model.com_height_m=0.15"])
    c = sc.config
    want = design.margins(
        design.RobotModel.from_mapping(c["model"]), c["controller"]["gains"], 0.005
    )
    code, out, err = _cli(
        capsys,
        "design",
        "margins",
        "s1",
        "--set",
        "period_s=0.005",
        "--set",
        "model.com_height_m=0.15",
    )
    assert code == 0, err
    assert "T = 0.005 s" in out and "S1 (lqr)" in out
    assert f"{want.phase_margin_deg:.2f} deg" in out and f"{want.delay_margin_ticks} ticks" in out
    assert f"{c['controller']['gains'][0]:.4f}" in out
    code, _, err = _cli(capsys, "design", "margins", "s1", "--gains", "1,2,3,4", "--r", "2")
    assert code == 2 and "give a scenario or --gains, --r, not both" in err
    code, _, err = _cli(capsys, "design", "margins", "--set", "period_s=0.002")
    assert code == 2 and "give one first" in err
    code, _, err = _cli(capsys, "design", "margins", "s3", "--set", "controller.mode=fuzzy")
    assert code == 2 and "'fuzzy'" in err and "controller.mode=lqr" in err
