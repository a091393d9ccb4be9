"""The paper's claims (docs/paper.md, § Claims) on the shipped scenarios, continuous mode.

Margins are stated against what was measured here (in the comment beside each assert; docs/paper.md,
§ Reference values, has an independent implementation's numbers): the numbers in the asserts are the
claim's threshold, not the measurement.
"""

from __future__ import annotations

import numpy as np
import pytest

from helpers import run_file


@pytest.fixture(scope="module")
def normal():
    return run_file("normal")


@pytest.fixture(scope="module")
def fault():
    return run_file("fault")


@pytest.fixture(scope="module")
def tloe():
    return run_file("tloe")


def tail(res, label):
    return np.array(res[label][1]["per_joint"]["rmse_late"])


def test_claim2_baselines_keep_larger_steady_state_errors_under_faults(fault):
    # Measured tail RMS (last 5 s): INFTSMC ≈ 8e-9 / 1.6e-7 rad, baselines ≈ 1.2e-2 / 1.8e-2 rad,
    # five orders of magnitude. The claim only says "larger"; we require 1000x per joint.
    for base in ("ntsmc", "nftsmc"):
        assert np.all(tail(fault, "inftsmc") * 1e3 < tail(fault, base)), base
    assert all(fault[c][0].status == "ok" for c in fault)


def test_claim3_lambda_hat_is_larger_with_faults_and_drifts_inside_the_boundary_layer(normal, fault):
    # With the paper's law (23), Λ̂ is larger with faults (measured 0.081 against 0.021 at 10 s;
    # we require 2x). It does not strictly settle: inside the boundary layer ϑ2 never vanishes, so
    # Λ̂ keeps creeping up (docs/paper.md, § Errata, 6). Measured late drift: 1.5e-4 /s (normal), 4.5e-3 /s
    # (fault, ‖ϑ2‖₁ ≈ 2.3e-3 from the persistent fault). The normal case slows by > 50x after its
    # transient (0.019 in the first second); we pin that, and the fault case's drift below 1e-2 /s.
    rate = {}
    finals = {}
    for name, res in (("normal", normal), ("fault", fault)):
        r = res["inftsmc"][0]
        lam = r.signals["lambda_hat"][:, 0]
        assert np.all(np.diff(lam) >= 0), name  # (23) only grows
        late = r.t >= r.t[-1] - 5.0
        rate[name] = (lam[-1] - lam[late][0]) / 5.0
        finals[name] = lam[-1]
    assert finals["fault"] > 2 * finals["normal"]
    r = normal["inftsmc"][0]
    lam_1s = r.signals["lambda_hat"][np.searchsorted(r.t, 1.0), 0]
    assert rate["normal"] < lam_1s / 50
    assert rate["fault"] < 1e-2


def test_claim3_holds_exactly_with_the_lambda_dead_zone():
    # The dead-zone option (lambda_deadzone, docs/paper.md, § Errata, 6) freezes Λ̂ once ‖ϑ2‖₁ is inside it:
    # then Λ̂ settles to a constant (no change at all over the last 5 s) and is larger with faults
    # (measured 0.042 against 0.019), and tracking is unchanged (tail within 1% of the paper law's).
    finals = {}
    for name in ("normal", "fault"):
        res = run_file(name, "controllers.inftsmc.lambda_deadzone=0.005")
        r, m = res["inftsmc"]
        lam = r.signals["lambda_hat"][:, 0]
        late = lam[r.t >= r.t[-1] - 5.0]
        assert late[-1] == late[0], name
        finals[name] = lam[-1]
        assert np.all(np.array(m["per_joint"]["rmse_late"]) < 1e-6), name
    assert finals["fault"] > 2 * finals["normal"]


def test_claim4_total_loss_needs_the_redundant_controller(tloe):
    plain, _ = tloe["inftsmc"]
    red, m = tloe["inftsmc_redundant"]
    # (32) alone loses stability after joint 2 is lost at 1 s: measured 1.68 s (docs/paper.md, § Reference values: ≈ 2.1 s).
    # The exact time moves with rounding (1.87 s before a pow was rewritten), hence 1.2-3 s.
    assert plain.status == "diverged" and 1.2 < plain.t_stop < 3.0
    # The redundant controller tracks (measured tail ≈ 1e-7 rad; we require < 1e-5 rad) and ρ̂
    # identifies the loss: ρ̂2 → 0 (require < 0.05), ρ̂1 stays near 1 (measured 0.99; require > 0.9).
    assert red.status == "ok"
    assert np.all(tail(tloe, "inftsmc_redundant") < 1e-5)
    rho = red.signals["rho_hat"][-1]
    assert rho[1] < 0.05 and rho[0] > 0.9
    assert np.all((red.signals["rho_hat"] >= 0) & (red.signals["rho_hat"] <= 1))


def test_claim1_as_measured_with_the_scenario_baseline_gains(normal):
    # Claim 1 (proposed and NFTSMC converge faster than NTSMC; proposed has the lowest steady-state
    # error) depends on baseline gains the paper does not give. With the gains of docs/paper.md,
    # § Baseline controllers, it does NOT hold, and this test pins what was measured rather than
    # re-tuning the baselines:
    # all three reach the integrator's floor (tail < 1e-6 rad), NFTSMC settles first (≈ 0.92 s
    # into |e| < 1e-2), NTSMC (≈ 1.50 s) before INFTSMC (≈ 1.56 s), and NTSMC's tail is lowest.
    settle = {c: normal[c][1]["overall"]["settling_time"] for c in normal}
    assert all(np.all(tail(normal, c) < 1e-6) for c in normal)
    assert settle["nftsmc"] < settle["ntsmc"] < settle["inftsmc"]
    assert np.all(tail(normal, "ntsmc") < tail(normal, "inftsmc"))
