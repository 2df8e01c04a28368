"""Sweeps: the same results from a serial run, a local pool and a real Dask cluster; resume;
a dying worker is retried; bad sweep files.

The sweeps run the native detector on the native engine (the same rows as the fmpy engine bit for
bit, tests/test_engine.py), so that the executor's paths, not the master loop, take the time; the
local pool runs the fmpy engine and must still give the serial rows bit for bit. The pythonfmu
detector in a pool of workers is the campaign's test (tests/test_system.py)."""

import os
from pathlib import Path

import pytest

from system.executor import CRASH_ONCE_ENV
from system.sweep import SweepConfig, SweepError, load_sweep, run_sweep, summarise_sweep

# A small sweep: two controller designs at a phase margin other than the default 60 deg,
# signatures armed after 5 closings, on the native engine.
SMALL = SweepConfig(learn=5, validate=2, impacts=1, en12453=(), crossover=(10.0, 40.0),
                    phase_margin=(50.0,), detector={"n_min": (5,)}, engine="native")


@pytest.fixture
def detector_fmu(native_fmu, engine_library):
    """The detector every sweep here runs: the native build, with the engine beside it."""
    return native_fmu


@pytest.fixture(scope="module")
def serial(plant_fmu, native_fmu, engine_library, tmp_path_factory):
    out = tmp_path_factory.mktemp("serial")
    target = run_sweep(SweepConfig(**{**SMALL.__dict__, "workers": 1}), out, plant_fmu, native_fmu,
                       progress=False)
    return out, target.read_bytes()


def test_sweep_has_one_row_per_closing_with_its_parameters(serial):
    out, data = serial
    lines = data.decode().splitlines()
    header = lines[0].split(",")
    for column in ("point", "crossover", "phase_margin", "Kp", "Ki", "detector.n_min", "seed",
                   "activation_ms_feekf", "activation_ms_motor", "activation_ms_inertial", "F_peak"):
        assert column in header
    per_point = 5 + 2 + 1 + 1  # learn, validate, stiff, soft
    assert len(lines) == 1 + 2 * per_point
    assert (out / "activation_vs_bandwidth.png").stat().st_size > 0


def test_each_point_runs_the_controller_designed_for_its_crossover_and_phase_margin(serial):
    import csv
    import io

    from system.controller import design_speed_controller

    out, data = serial
    rows = list(csv.DictReader(io.StringIO(data.decode())))
    points = {(float(r["crossover"]), float(r["phase_margin"]), float(r["Kp"]), float(r["Ki"]))
              for r in rows}
    assert {p[:2] for p in points} == {(10.0, 50.0), (40.0, 50.0)}
    for crossover, phase_margin, Kp, Ki in points:
        design = design_speed_controller(crossover=crossover, phase_margin=phase_margin)
        assert (Kp, Ki) == pytest.approx((design.Kp, design.Ki), rel=1e-12)


def test_motor_side_slows_with_a_slower_speed_loop_while_feekf_does_not(serial):
    out, _ = serial
    table = summarise_sweep(out / "sweep.csv")
    rows = [line.split("|")[1:-1] for line in table.splitlines()[2:]]
    slow, fast = rows  # crossover 10 and 40 rad/s
    ms = lambda cell: float(cell.split("±")[0])  # noqa: E731
    # columns: Kp, crossover, phase_margin, detector.n_min, stiff F/I/M, soft F/I/M, alarms
    assert ms(slow[9]) > ms(fast[9])  # soft impact, motor-side
    assert abs(ms(slow[7]) - ms(fast[7])) < 5  # soft impact, FEEKF barely moves


def test_local_pool_gives_the_serial_results_bit_for_bit(plant_fmu, detector_fmu, serial, tmp_path):
    """On the fmpy engine too: a worker's master loop is the reference one."""
    target = run_sweep(SweepConfig(**{**SMALL.__dict__, "workers": 2, "engine": "fmpy"}), tmp_path,
                       plant_fmu, detector_fmu, progress=False)
    assert target.read_bytes() == serial[1]


def test_dask_cluster_gives_the_serial_results_bit_for_bit(plant_fmu, detector_fmu, serial, tmp_path):
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        sweep = SweepConfig(**{**SMALL.__dict__, "scheduler": cluster.scheduler_address})
        target = run_sweep(sweep, tmp_path, plant_fmu, detector_fmu, progress=False)
    assert target.read_bytes() == serial[1]


def test_interrupted_sweep_resumes_without_recomputing_finished_points(plant_fmu, detector_fmu, serial,
                                                                      tmp_path):
    out, data = serial
    points = tmp_path / "points"
    points.mkdir()
    finished = sorted((out / "points").iterdir())
    kept = points / finished[0].name
    kept.write_bytes(finished[0].read_bytes())  # as if the sweep stopped after one point
    before = kept.stat().st_mtime_ns
    lines = []
    target = run_sweep(SweepConfig(**{**SMALL.__dict__, "workers": 1}), tmp_path, plant_fmu,
                       detector_fmu, progress=False, log=lines.append)
    assert kept.stat().st_mtime_ns == before  # not recomputed
    assert any("resuming: 1 of 2 points already done" in line for line in lines)
    assert target.read_bytes() == data


def test_a_dying_worker_is_reported_and_its_point_retried(plant_fmu, detector_fmu, serial, tmp_path,
                                                          monkeypatch):
    monkeypatch.setenv(CRASH_ONCE_ENV, str(tmp_path / "crashed"))  # each point kills its first worker
    lines = []
    target = run_sweep(SweepConfig(**{**SMALL.__dict__, "workers": 2}), tmp_path / "out", plant_fmu,
                       detector_fmu, progress=False, log=lines.append)
    assert sum("its worker died; retrying once" in line for line in lines) >= 1
    assert len(os.listdir(tmp_path / "crashed")) == 2
    assert target.read_bytes() == serial[1]


@pytest.mark.parametrize("text, message", [
    ("[sweep]\nlearn = 0\n", "[sweep] learn must be a positive integer"),
    ("[sweep]\nworkerz = 2\n", "[sweep] workerz is not a sweep key"),
    ("[controller]\ncrossover = ['fast']\n", "[controller] crossover must be a number"),
    ("[controller]\ncrossover = [10.0]\nKp = [0.1]\nKi = [1.0]\n", "not both"),
    ("[controller]\nKp = [0.1]\n", "Kp and Ki go together"),
    ("[grid]\nx = 1\n", "unknown table [grid]"),
    ("[plant]\nv_maxx = [0.1]\n", "[plant] v_maxx is not a GatePlant parameter"),
    ("[plant]\nreverse_enabled = [1.0]\n", "[plant] reverse_enabled must be true or false"),
    ("[plant]\nx_obstacle = [1.0]\n", "[plant] x_obstacle is set by the [scenario] table"),
    ("[controller]\ncrossover = [10.0]\n[plant]\nKp = [0.1]\n",
     "[plant] Kp: the controller gains are swept in [controller]"),
])
def test_bad_sweep_file_fails_with_one_line_naming_the_key(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(SweepError) as error:
        load_sweep(path)
    assert message in str(error.value) and str(path) in str(error.value)
    assert "\n" not in str(error.value)


def test_sweep_file_is_read(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text("[sweep]\nvalidate = 3\n[controller]\ncrossover = [5, 10]\n[detector]\nk_feekf = [5.0, 6.0]\n")
    sweep = load_sweep(path)
    assert len(sweep.points()) == 4 and sweep.validate == 3
    assert Path(path).exists()


def test_example_files_are_valid():
    from system.scenario import load_scenario

    examples = Path(__file__).resolve().parent.parent / "examples"
    sweep = load_sweep(examples / "bandwidth_sweep.toml")
    assert [p["crossover"] for p in sweep.points()] == [5.0, 10.0, 20.0, 40.0, 60.0]
    scenario = load_scenario(examples / "soft_impact.toml")
    assert scenario.impact == "soft" and scenario.stop_on == "feekf"


# ------------------------------------------------------------------------- plant parameters

def test_a_swept_plant_parameter_reaches_the_plant_and_its_signature(plant_fmu, detector_fmu, tmp_path):
    import csv

    sweep = SweepConfig(learn=5, validate=1, impacts=1, en12453=(), plant={"v_max": (0.1, 0.2)},
                        detector={"n_min": (5,)}, workers=1, engine="native")
    target = run_sweep(sweep, tmp_path, plant_fmu, detector_fmu, progress=False)
    rows = list(csv.DictReader(open(target)))
    assert {r["plant.v_max"] for r in rows} == {"0.1", "0.2"}
    for r in rows:
        if r["phase"] in ("stiff", "soft"):  # contact at cruise speed: the swept one
            assert float(r["v_contact"]) == pytest.approx(float(r["plant.v_max"]), rel=0.05)
            assert r["activation_ms_feekf"] != "nan", "a signature learned at another speed?"
        if r["phase"] == "validate":
            assert r["t_detect_feekf"] == "nan"
    slow, fast = (max(float(r["t_end"]) for r in rows if r["phase"] == "learn" and r["plant.v_max"] == v)
                  for v in ("0.1", "0.2"))
    assert slow > 1.7 * fast  # learning closings of the slow profile take about twice as long
    table = summarise_sweep(target)
    assert "plant.v_max" in table.splitlines()[0]


def test_cli_plant_axis_with_a_bad_name_exits_with_one_line(tmp_path):
    import subprocess
    import sys

    result = subprocess.run([sys.executable, "-m", "system.cli", "sweep", "--plant", "m_leaff=600,700",
                             "--output", str(tmp_path)], capture_output=True, text=True)
    assert result.returncode != 0
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "m_leaff" in lines[0]
