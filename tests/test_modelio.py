"""Tests of dspolicy.modelio: JSON save/load of fitted dynamical systems."""

import copy
import json

import numpy as np
import pytest

from dspolicy import GMRDS, StableDS
from dspolicy.exceptions import DSPolicyError, ModelFileError
from dspolicy.learn.modelio import FORMAT, FORMAT_VERSION, load_model, model_from_dict, model_to_dict

ARRAYS = ("priors_", "means_x_", "covariances_x_", "A_", "b_", "attractor_", "means_", "covariances_")


@pytest.fixture(scope="module")
def saved(tmp_path_factory, stable_lasa, gmr_lasa):
    """Paths of the two fitted LASA models, saved once."""
    d = tmp_path_factory.mktemp("models")
    paths = {"StableDS": d / "stable.json", "GMRDS": d / "gmr.json"}
    stable_lasa.save(paths["StableDS"])
    gmr_lasa.save(paths["GMRDS"])
    return paths


@pytest.fixture(scope="module")
def docs(saved):
    return {k: json.loads(p.read_text()) for k, p in saved.items()}


def _model(name, stable_lasa, gmr_lasa):
    return stable_lasa if name == "StableDS" else gmr_lasa


def _write(tmp_path, doc, name="m.json"):
    p = tmp_path / name
    p.write_text(json.dumps(doc))
    return p


# --------------------------------------------------------------------------
# round trip
# --------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["StableDS", "GMRDS"])
def test_round_trip_predicts_identically(name, saved, stable_lasa, gmr_lasa, lasa_demos):
    original = _model(name, stable_lasa, gmr_lasa)
    cls = type(original)
    for loaded in (load_model(saved[name]), cls.load(saved[name])):
        assert type(loaded) is cls
        assert loaded.get_params() == original.get_params()
        for attr in ARRAYS:
            np.testing.assert_array_equal(getattr(loaded, attr), getattr(original, attr), err_msg=attr)
        X, _ = lasa_demos.stacked()
        np.testing.assert_allclose(loaded.predict(X), original.predict(X), rtol=1e-12, atol=1e-12)
        x0 = lasa_demos.positions[:, 0]
        np.testing.assert_allclose(loaded.simulate(x0, dt=0.01, n_steps=50),
                                   original.simulate(x0, dt=0.01, n_steps=50), rtol=1e-12, atol=1e-12)
        assert loaded.check_stability() == original.check_stability()


def test_stable_round_trip_keeps_fit_information(saved, stable_lasa):
    loaded = StableDS.load(saved["StableDS"])
    assert loaded.objective_value_ == stable_lasa.objective_value_
    assert loaded.fit_info_["K"] == stable_lasa.fit_info_["K"]
    assert loaded.fit_info_["restarts"] == stable_lasa.fit_info_["restarts"]
    assert loaded.check_stability().stable


@pytest.mark.parametrize("name", ["StableDS", "GMRDS"])
def test_file_layout(name, docs, stable_lasa, gmr_lasa):
    doc = docs[name]
    model = _model(name, stable_lasa, gmr_lasa)
    assert doc["format"] == FORMAT == "dspolicy-model"
    assert doc["format_version"] == FORMAT_VERSION == 1
    assert doc["class"] == name
    assert doc["n_dims"] == 2 and doc["n_components"] == 5
    assert doc["params"] == model.get_params()
    assert np.shape(doc["A"]) == (5, 2, 2)
    assert np.shape(doc["covariances_x"]) == (5, 2, 2)
    assert np.shape(doc["attractor"]) == (2,)


def test_model_to_dict_from_dict_round_trip(stable_lasa):
    doc = json.loads(json.dumps(model_to_dict(stable_lasa)))
    m = model_from_dict(doc)
    np.testing.assert_array_equal(m.A_, stable_lasa.A_)


def test_save_overwrites_and_leaves_no_temporary(tmp_path, gmr_lasa, stable_lasa):
    p = tmp_path / "m.json"
    gmr_lasa.save(p)
    stable_lasa.save(p)
    assert isinstance(load_model(p), StableDS)
    assert sorted(x.name for x in tmp_path.iterdir()) == ["m.json"]


def test_save_unfitted_raises(tmp_path):
    with pytest.raises(RuntimeError, match="not fitted"):
        StableDS().save(tmp_path / "m.json")


# --------------------------------------------------------------------------
# corrupt files
# --------------------------------------------------------------------------


def test_model_file_error_is_a_value_error():
    assert issubclass(ModelFileError, DSPolicyError)
    assert issubclass(ModelFileError, ValueError)


def test_not_json(tmp_path):
    p = tmp_path / "m.json"
    p.write_text("this is not JSON\n")
    with pytest.raises(ModelFileError, match="not valid JSON"):
        load_model(p)


def test_binary_garbage(tmp_path):
    p = tmp_path / "m.json"
    p.write_bytes(b"\xff\xfe\x00\x81binary")
    with pytest.raises(ModelFileError, match="corrupt"):
        load_model(p)


def test_truncated_file(tmp_path, saved):
    text = saved["StableDS"].read_text()
    for cut in (0, 1, len(text) // 2, len(text) - 2):
        p = tmp_path / f"cut{cut}.json"
        p.write_text(text[:cut])
        with pytest.raises(ModelFileError, match="JSON"):
            load_model(p)


def test_empty_file(tmp_path):
    p = tmp_path / "m.json"
    p.write_text("")
    with pytest.raises(ModelFileError):
        load_model(p)


def test_missing_file(tmp_path):
    with pytest.raises(ModelFileError, match="no such model file"):
        load_model(tmp_path / "does-not-exist.json")
    with pytest.raises(ModelFileError, match="no such model file"):
        StableDS.load(tmp_path / "does-not-exist.json")


def test_directory_instead_of_file(tmp_path):
    # an unreadable path is an input problem too: ModelFileError (a ValueError), not OSError
    with pytest.raises(ModelFileError):
        load_model(tmp_path)


@pytest.mark.parametrize("doc", [[], "x", 3, None, {}], ids=["list", "str", "int", "null", "empty"])
def test_json_but_not_a_model(tmp_path, doc):
    with pytest.raises(ModelFileError, match="not a dspolicy model"):
        load_model(_write(tmp_path, doc))


def test_wrong_format(tmp_path, docs):
    doc = copy.deepcopy(docs["StableDS"])
    doc["format"] = "sklearn-model"
    with pytest.raises(ModelFileError, match="not a dspolicy model"):
        load_model(_write(tmp_path, doc))


@pytest.mark.parametrize("version", [2, 0, "1", None])
def test_unknown_format_version(tmp_path, docs, version):
    doc = copy.deepcopy(docs["StableDS"])
    doc["format_version"] = version
    with pytest.raises(ModelFileError, match="format_version"):
        load_model(_write(tmp_path, doc))


def test_missing_format_version(tmp_path, docs):
    doc = copy.deepcopy(docs["GMRDS"])
    del doc["format_version"]
    with pytest.raises(ModelFileError, match="format_version"):
        load_model(_write(tmp_path, doc))


def test_unknown_class(tmp_path, docs):
    doc = copy.deepcopy(docs["StableDS"])
    doc["class"] = "SEDS"
    with pytest.raises(ModelFileError, match="unknown model class 'SEDS'"):
        load_model(_write(tmp_path, doc))


@pytest.mark.parametrize("name", ["StableDS", "GMRDS"])
@pytest.mark.parametrize("field", ["priors", "means_x", "covariances_x", "A", "b", "attractor"])
def test_missing_field(tmp_path, docs, name, field):
    doc = copy.deepcopy(docs[name])
    del doc[field]
    with pytest.raises(ModelFileError, match=f"missing field '{field}'"):
        load_model(_write(tmp_path, doc))


@pytest.mark.parametrize("field", ["n_dims", "n_components"])
def test_missing_size(tmp_path, docs, field):
    doc = copy.deepcopy(docs["StableDS"])
    del doc[field]
    with pytest.raises(ModelFileError, match="n_dims and n_components"):
        load_model(_write(tmp_path, doc))


@pytest.mark.parametrize("name", ["StableDS", "GMRDS"])
def test_missing_state(tmp_path, docs, name):
    doc = copy.deepcopy(docs[name])
    del doc["state"]
    with pytest.raises(ModelFileError, match="state"):
        load_model(_write(tmp_path, doc))


@pytest.mark.parametrize("field, edit", [
    ("A", lambda a: a[:-1]),                         # K - 1 matrices
    ("A", lambda a: [row[:1] for row in a]),         # (K, 1, d)
    ("b", lambda b: b[0]),                           # (d,)
    ("priors", lambda p: p + [0.0]),                 # K + 1
    ("attractor", lambda x: x + [0.0]),              # d + 1
    ("covariances_x", lambda c: [[r[:1] for r in m] for m in c]),
    ("means_x", lambda m: [[1.0, 2.0], [3.0]]),      # ragged
])
def test_wrong_shape(tmp_path, docs, field, edit):
    doc = copy.deepcopy(docs["StableDS"])
    doc[field] = edit(doc[field])
    with pytest.raises(ModelFileError, match=field):
        load_model(_write(tmp_path, doc))


def test_n_dims_inconsistent_with_arrays(tmp_path, docs):
    doc = copy.deepcopy(docs["GMRDS"])
    doc["n_dims"] = 3
    with pytest.raises(ModelFileError, match="shape"):
        load_model(_write(tmp_path, doc))


def test_non_numeric_field(tmp_path, docs):
    doc = copy.deepcopy(docs["GMRDS"])
    doc["b"] = [["a", "b"]] * 5
    with pytest.raises(ModelFileError, match="'b'"):
        load_model(_write(tmp_path, doc))


@pytest.mark.parametrize("name", ["StableDS", "GMRDS"])
@pytest.mark.parametrize("field, index", [("b", (0, 0)), ("A", (1, 0, 1)), ("priors", (2,)),
                                          ("attractor", (0,)), ("means_x", (4, 1))])
@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_nan_or_inf(tmp_path, docs, name, field, index, value):
    doc = copy.deepcopy(docs[name])
    target = doc[field]
    for i in index[:-1]:
        target = target[i]
    target[index[-1]] = value
    p = tmp_path / "m.json"
    p.write_text(json.dumps(doc))  # json writes NaN / Infinity
    with pytest.raises(ModelFileError, match=f"'{field}'.*NaN or inf|priors"):
        load_model(p)


@pytest.mark.parametrize("name", ["StableDS", "GMRDS"])
def test_non_positive_definite_covariance(tmp_path, docs, name):
    doc = copy.deepcopy(docs[name])
    doc["covariances_x"][3] = [[1.0, 2.0], [2.0, 1.0]]  # eigenvalues 3 and -1
    with pytest.raises(ModelFileError, match="positive definite"):
        load_model(_write(tmp_path, doc))


def test_bad_priors(tmp_path, docs):
    doc = copy.deepcopy(docs["GMRDS"])
    doc["priors"] = [0.5, 0.5, 0.5, 0.5, -1.0]
    with pytest.raises(ModelFileError, match="priors"):
        load_model(_write(tmp_path, doc))
    doc["priors"] = [0.1] * 5
    with pytest.raises(ModelFileError, match="priors"):
        load_model(_write(tmp_path, doc))


def test_bad_constructor_parameters(tmp_path, docs):
    doc = copy.deepcopy(docs["StableDS"])
    doc["params"]["learning_rate"] = 0.1
    with pytest.raises(ModelFileError, match="constructor"):
        load_model(_write(tmp_path, doc))
    doc["params"] = [1, 2]
    with pytest.raises(ModelFileError, match="params"):
        load_model(_write(tmp_path, doc))


def test_stable_file_edited_to_be_unstable(tmp_path, docs):
    doc = copy.deepcopy(docs["StableDS"])
    doc["A"] = [np.eye(2).tolist()] * 5
    with pytest.raises(ModelFileError, match="stability condition"):
        load_model(_write(tmp_path, doc))
    with pytest.raises(ModelFileError, match="stability condition"):
        StableDS.load(_write(tmp_path, doc, "again.json"))


def test_stable_file_edited_to_break_the_bias_condition(tmp_path, docs):
    # A_k untouched, but the attractor moved: b_k != -A_k x_g
    doc = copy.deepcopy(docs["StableDS"])
    doc["attractor"] = [x + 10.0 for x in doc["attractor"]]
    with pytest.raises(ModelFileError, match="stability condition"):
        load_model(_write(tmp_path, doc))


def test_stable_file_edited_to_lose_the_margin(tmp_path, docs):
    # A + A^T = -eps/2 I: negative definite, but below the margin eps the file records
    doc = copy.deepcopy(docs["StableDS"])
    eps = doc["params"]["eps"]
    A = -0.25 * eps * np.eye(2)
    xg = np.asarray(doc["attractor"])
    doc["A"] = [A.tolist()] * 5
    doc["b"] = [(-A @ xg).tolist()] * 5
    with pytest.raises(ModelFileError, match="stability condition"):
        load_model(_write(tmp_path, doc))


def test_unstable_gmrds_file_loads(saved, gmr_lasa):
    # GMRDS makes no stability promise: its (unstable) file loads fine
    assert not gmr_lasa.check_stability().stable
    assert isinstance(load_model(saved["GMRDS"]), GMRDS)


def test_load_wrong_class(saved):
    with pytest.raises(ModelFileError, match="GMRDS, not a StableDS"):
        StableDS.load(saved["GMRDS"])
    with pytest.raises(ModelFileError, match="StableDS, not a GMRDS"):
        GMRDS.load(saved["StableDS"])
