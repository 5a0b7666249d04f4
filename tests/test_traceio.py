"""Trace formats: npz, .mat, netCDF and CSV round-trip names, units, shapes and values."""
from __future__ import annotations

import json

import numpy as np
import pytest

from symform import scenario, traceio
from symform.cli import main
from symform.errors import ParameterError, ResultFileError
from symform.simulate import SimulationResult, simulate


@pytest.fixture(scope="module")
def result():
    sc = scenario.paper().with_sim(horizon=0.02)
    f = sc.formation("SIDO")
    theta0 = np.random.default_rng(0).uniform(-0.1, 0.1, (4, 3))     # no two columns alike
    return simulate(f, f.initial_state(theta0, sc.omega0), dt=sc.sim.dt, horizon=sc.sim.horizon,
                    sample_every=sc.sim.sample_every, meta={"scenario": "paper"})


FORMATS = ["npz", "mat", "csv"] + (["nc"] if traceio.netcdf_available() else [])


@pytest.mark.parametrize("fmt", FORMATS)
def test_every_format_round_trips_names_units_shapes_and_values(result, tmp_path, fmt):
    files = traceio.save(result, tmp_path / "run", fmt)
    assert files[0].name == "run" + traceio.FORMATS[fmt]
    back = traceio.load(files[0])
    for name in traceio.ARRAYS:
        a, b = getattr(result, name), getattr(back, name)
        assert a.shape == b.shape and a.dtype.kind == b.dtype.kind, name
        assert np.array_equal(a, b), name          # exact: binary formats, and 17 digits in CSV
    assert back.layout == result.layout and back.signal_layout == result.signal_layout
    assert back.meta == result.meta
    assert back["theta[2].roll"].tolist() == result["theta[2].roll"].tolist()


def test_mat_files_load_in_scipy_with_labels_and_units(result, tmp_path):
    from scipy.io import loadmat

    (path,) = traceio.save(result, tmp_path / "run.mat")
    m = loadmat(path)
    assert m["x"].shape == result.x.shape and m["time"].shape == (result.time.size, 1)
    labels = [str(v[0]) for v in m["x_labels"].ravel()]
    unit = dict(zip(labels, (str(v[0]) if v.size else "" for v in m["x_units"].ravel())))
    assert labels == result.layout.labels()
    assert unit["theta[1].roll"] == "rad" and unit["omega[4].yaw"] == "rad/s"
    assert str(m["time_units"][0]) == "s"
    k = labels.index("theta[3].pitch")
    assert np.array_equal(m["x"][:, k], result["theta[3].pitch"])
    assert json.loads(str(m["symform_json"][0]))["format"] == "symform-result"


def test_npz_is_uncompressed_by_default_and_compressed_on_request(result, tmp_path):
    import zipfile

    plain, _ = traceio.save(result, tmp_path / "a")
    packed, _ = traceio.save(result, tmp_path / "b", compress=True)
    with zipfile.ZipFile(plain) as z:
        assert {i.compress_type for i in z.infolist()} == {zipfile.ZIP_STORED}
    with zipfile.ZipFile(packed) as z:
        assert {i.compress_type for i in z.infolist()} == {zipfile.ZIP_DEFLATED}
    assert np.array_equal(traceio.load(packed).x, result.x)
    # SimulationResult.save keeps its signature and writes the uncompressed pair
    npz, js = result.save(tmp_path / "c")
    assert (npz.name, js.name) == ("c.npz", "c.json")
    assert np.array_equal(SimulationResult.load(js).signals, result.signals)


def test_a_csv_pair_from_two_saves_is_detected(result, tmp_path):
    traceio.save(result, tmp_path / "a", "csv")
    traceio.save(result.truncated(3), tmp_path / "b", "csv")
    (tmp_path / "a.csv").write_text((tmp_path / "b.csv").read_text())
    with pytest.raises(ResultFileError, match="different saves"):
        traceio.load(tmp_path / "a.csv")


def test_bad_format_names_the_choices(result, tmp_path):
    with pytest.raises(ParameterError, match=r"format: expected one of npz, mat, nc, csv, received 'hdf'"):
        traceio.save(result, tmp_path / "run", "hdf")
    with pytest.raises(ResultFileError, match="run.mat is missing"):
        traceio.load(tmp_path / "run.mat")


def test_symform_simulate_format_option(tmp_path):
    cfg = tmp_path / "tiny.toml"
    cfg.write_text('name = "tiny"\nprotocols = ["COM"]\n[simulation]\nhorizon = 0.01\n')
    assert main(["simulate", "--config", str(cfg), "--out", str(tmp_path / "o"), "--format", "mat", "--quiet"]) == 0
    back = traceio.load(tmp_path / "o" / "tiny_COM_exact.mat")
    assert back.protocol == "COM" and back.time[-1] == pytest.approx(0.01)
