"""A signature that learns only weather: detect and update (mode 2) merges per method, bounded by
the commissioned signature (docs/learning.md), in both builds alike.

GatePlant closings on the native engine; the two builds compared on short synthetic closings.
"""
from __future__ import annotations

import json
import shutil

import pytest

from feekf_fmu import params
from feekf_fmu.detector import Detector, signature_curves
from feekf_fmu.signature import SignatureSet
from system.detector_host import DetectorHost
from system.scenario import Scenario
from system.simulation import GateSystem
from short_closings import short_closings
from feekf_fmu.methods import NAMES


DRAG_ZONE = (1.0, 1.5)  # [m], the plant's drag zone
S0 = params.START_SAMPLES + params.DWELL_SAMPLES


def zone_indices():
    return range(S0 + int(DRAG_ZONE[0] / params.SIGNATURE_RESOLUTION),
                 S0 + int(DRAG_ZONE[1] / params.SIGNATURE_RESOLUTION))


def curves(path, **values):
    sig = SignatureSet.load(str(path), Detector().learned_with, 1.0)
    return sig, signature_curves(sig, Detector().k_factors, params.STD_WINDOW, params.N_MIN,
                                 values.get("drift_total_max", params.DRIFT_TOTAL_MAX))


@pytest.fixture(scope="module")
def system(plant_fmu, native_fmu, engine_library):
    with GateSystem(plant_fmu, native_fmu, engine="native") as s:
        yield s


def commission(native_signature, folder):
    """A copy of the session's commissioned signature (n_min calm closings, mode 0)."""
    path = folder / "signature.json"
    shutil.copy(native_signature, path)
    return path


@pytest.fixture
def commissioned(native_signature, tmp_path):
    return commission(native_signature, tmp_path)


def grow_drag(system, path, step, n, track=False, **values):
    """Mode 2 closings with the stop on `force` and a drag growing by `step` N each; stops at the
    first force flag. Returns one row per closing: drag [N], the methods that flagged, service
    at its start, n_closings after it, and with `track` the largest rise of the force threshold
    in the zone over the commissioned one after it [commissioned bands] and where [index]."""
    if track:
        _, start = curves(path, **values)
        thr_c, band = start["thresholds"]["force"], start["bands"]["force"]
    rows = []
    for j in range(n):
        drag = step * (j + 1)
        r = system.run(Scenario(impact="none", seed=1000 + j, stop_on="force",
                                plant={"drag_force": drag, "drag_start": DRAG_ZONE[0],
                                       "drag_end": DRAG_ZONE[1]}),
                       {"mode": params.MODE_DETECT_AND_UPDATE, "signature_file": str(path),
                        **values})
        row = {"drag": drag, "flags": {m for m in NAMES if r[f"impact_{m}"].any()},
               "service": bool(system.detector.get("service")),
               "n_closings": system.detector.get("n_closings")}
        if track:
            _, now = curves(path, **values)
            thr = now["thresholds"]["force"]
            row["rise"], row["at"] = max(((thr[i] - thr_c[i]) / band[i], i) for i in zone_indices())
        rows.append(row)
        if "force" in row["flags"]:
            break
    return rows


@pytest.fixture(scope="module")
def drag_chain(system, native_signature, tmp_path_factory):
    """A drag growing 5 N per closing over the drag zone, on defaults (the chain and its file)."""
    path = commission(native_signature, tmp_path_factory.mktemp("drag_chain"))
    return grow_drag(system, path, 5.0, 60, track=True), path


def test_a_slowly_growing_drag_is_flagged_before_the_threshold_passes_the_bound(drag_chain):
    rows, _ = drag_chain
    assert "force" in rows[-1]["flags"] or rows[-1]["service"], rows
    assert all(r["rise"] <= params.DRIFT_TOTAL_MAX for r in rows), rows
    assert rows[-1]["drag"] <= 150.0, rows  # about 1.5 bands of the cruise's 90 N


def test_a_closing_flagged_only_by_an_unwired_method_still_merges_into_force(drag_chain):
    rows, path = drag_chain
    unwired_only = [r for r in rows if r["flags"] and "force" not in r["flags"]]
    assert unwired_only, rows
    # the force method's own count at a cruise index outside the zone: one per closing it learned
    sig, _ = curves(path)
    i = S0 + int(0.5 / params.SIGNATURE_RESOLUTION)
    learned = sig.stats["force"].W[i] - sig.commissioned.stats["force"].W[i]
    assert learned >= len(unwired_only), (learned, rows)


@pytest.mark.parametrize("drag", [0.0, 1.0])
def test_a_soft_body_where_the_drag_was_learned_is_stopped_within_en12453(system, drag_chain,
                                                                        tmp_path, drag):
    """After the chain, a soft body at the drag zone's place of the largest rise of the
    threshold, in detect mode with the stop on force: with the drag gone (the threshold raised,
    nothing left to push it over) and with the last drag still there."""
    from system.en12453 import T_END, force_figures, judge
    from system.simulation import first_contact_time

    rows, learned = drag_chain
    path = tmp_path / "signature.json"
    shutil.copy(learned, path)
    at = max(rows, key=lambda r: r["rise"])["at"]
    x = round((at - S0) * params.SIGNATURE_RESOLUTION + 0.002, 4)
    plant = {"drag_force": drag * rows[-1]["drag"], "drag_start": DRAG_ZONE[0],
             "drag_end": DRAG_ZONE[1]}
    r = system.run(Scenario(impact="soft", x_obstacle=x, seed=3000, stop_on="force",
                            duration=20.0 + T_END, after_contact=T_END + 0.05, plant=plant),
                   {"mode": params.MODE_DETECT, "signature_file": str(path)})
    contact = first_contact_time(r)
    assert contact == contact and r["impact_force"].any()
    figures = force_figures(r["time"], r["F_contact"], contact)
    verdict = judge(3.0 - x, figures["F_peak"], figures["t_release"], figures["F_end"])
    assert verdict.passes, (x, figures, str(verdict))


def test_the_total_bound_raises_service_and_pins_the_commissioned_threshold(system, commissioned):
    values = {"drift_total_max": 0.2}  # a tight bound: reached before the drag is flagged
    rows = grow_drag(system, commissioned, 5.0, 30, **values)
    assert any(r["service"] for r in rows), rows
    sig, c = curves(commissioned, **values)
    pinned = [i for i, p in enumerate(c["pinned"]["force"]) if p]
    assert pinned
    com = sig.commissioned.stats["force"]
    for i in pinned:  # the commissioned threshold and mean apply there
        assert c["means"]["force"][i] == com.mean[i]
        assert c["thresholds"]["force"][i] == pytest.approx(com.mean[i] + c["bands"]["force"][i],
                                                           rel=1e-12)


def test_service_names_the_method_that_drifted(system, commissioned):
    """Cold grease (friction x1.4) drifts the FEEKF's c = F/v past the total bound where the leaf
    is slow, while the force method follows it with its offset: service_feekf (and service) is
    raised, service_force is not, so the maintenance call wired beside the force stop stays quiet."""
    from system.reliability import condition

    for j in range(30):
        system.run(Scenario(impact="none", seed=2000 + j, stop_on="force",
                            plant=condition("friction_x1.4").plant),
                   {"mode": params.MODE_DETECT_AND_UPDATE, "signature_file": str(commissioned)})
    detector = system.detector
    service = {name: bool(detector.get(f"service_{name}")) for name in NAMES}
    assert service["feekf"] and not service["force"], service
    assert bool(detector.get("service")) == any(service.values())
    _, c = curves(commissioned)
    assert {name: any(c["pinned"][name]) for name in NAMES} == service


def test_without_the_total_bound_no_service(system, commissioned):
    rows = grow_drag(system, commissioned, 5.0, 30, drift_total_max=1e9)
    assert not any(r["service"] for r in rows), rows


@pytest.mark.parametrize("residual_max, learned", [(params.MERGE_RESIDUAL_MAX, False),
                                                    (1e9, True)])
def test_a_method_near_its_threshold_does_not_learn_the_closing(system, commissioned,
                                                                residual_max, learned):
    """A 70 N drag appearing at once, most of the force band at the zone's entry and not
    flagged there: the force method does not learn it (its residual stays at
    merge_residual_max), but for the rule."""
    before, _ = curves(commissioned)
    r = system.run(Scenario(impact="none", seed=2100, stop_on="force",
                            plant={"drag_force": 70.0, "drag_start": DRAG_ZONE[0],
                                   "drag_end": DRAG_ZONE[1]}),
                   {"mode": params.MODE_DETECT_AND_UPDATE, "signature_file": str(commissioned),
                    "merge_residual_max": residual_max})
    assert not r["impact_force"].any()
    after, _ = curves(commissioned)
    i = S0 + int(0.5 / params.SIGNATURE_RESOLUTION)
    assert (after.stats["force"].W[i] > before.stats["force"].W[i]) == learned


@pytest.mark.parametrize("step, within", [(params.DRIFT_STEP_MAX, True), (1e9, False)])
def test_each_closing_moves_the_mean_by_at_most_the_step_bound(system, commissioned, step, within):
    """With forgetting 0.3 a closing weighs about as much as the whole signature: a 60 N drag
    would move the mean by most of it, the step bound holds it to drift_step_max bands."""
    values = {"forgetting": 0.3, "drift_step_max": step, "merge_residual_max": 10.0}
    before, c = curves(commissioned)
    system.run(Scenario(impact="none", seed=2000, plant={"drag_force": 60.0,
                                                          "drag_start": DRAG_ZONE[0],
                                                          "drag_end": DRAG_ZONE[1]}),
               {"mode": params.MODE_DETECT_AND_UPDATE, "signature_file": str(commissioned),
                **values})
    after = SignatureSet.load(str(commissioned), Detector().learned_with, 0.3)
    moves = [abs(after.stats["force"].mean[i] - before.stats["force"].mean[i]) / c["bands"]["force"][i]
             for i in zone_indices()]
    assert (max(moves) <= params.DRIFT_STEP_MAX * (1 + 1e-9)) == within, max(moves)


RECORD = ["threshold_force", "threshold_motor", "F_offset", "F_hat", "c_hat"]


def test_both_builds_adapt_alike(detector_fmu, native_fmu, tmp_path):
    """Learn n_min short closings, then detect and update on closings with a step force (a
    resistance the signature must not absorb whole), with a total bound tight enough to be
    reached: both builds write the same file, raise service alike, and then detect on it with
    the same thresholds sample for sample."""
    learn = short_closings(params.N_MIN, 40)
    update = short_closings(6, 41, obstacle="step", t_step=1.5, F_step=25.0)
    probe = short_closings(1, 42, obstacle="step", t_step=1.5, F_step=60.0)
    bound = {"drift_total_max": 0.1}
    files, runs = {}, {}
    for build, fmu in (("python", detector_fmu), ("native", native_fmu)):
        path = tmp_path / f"{build}.json"
        with DetectorHost(fmu, build) as host:
            for j in range(params.N_MIN):
                host.run_closing(*learn.closing(j), mode=params.MODE_LEARN, signature_file=str(path))
            for j in range(6):
                host.run_closing(*update.closing(j), mode=params.MODE_DETECT_AND_UPDATE,
                                 signature_file=str(path), **bound)
            runs[build] = host.run_closing(*probe.closing(0), record=RECORD,
                                           mode=params.MODE_DETECT, signature_file=str(path),
                                           **bound)
            files[build] = json.loads(path.read_text())
    py, na = files["python"], files["native"]
    assert py["n_closings"] == na["n_closings"] > params.N_MIN
    assert runs["python"]["service"] and runs["native"]["service"]
    for build in ("python", "native"):  # service is that of any method; each method's its own
        per_method = [runs[build][f"service_{name}"] for name in NAMES]
        assert runs[build]["service"] == any(per_method)
    assert ([runs["python"][f"service_{name}"] for name in NAMES]
            == [runs["native"][f"service_{name}"] for name in NAMES])
    for record in ("signals", "commissioned"):
        a = py[record] if record == "signals" else py[record]["signals"]
        b = na[record] if record == "signals" else na[record]["signals"]
        for name in NAMES:
            for column, values in a[name].items():
                assert values == pytest.approx(b[name][column], rel=1e-9, abs=1e-9), (record, name, column)
    assert py["signals"] != py["commissioned"]["signals"]
    for name in RECORD:
        assert runs["python"][name] == pytest.approx(runs["native"][name], rel=1e-9, abs=1e-9), name
