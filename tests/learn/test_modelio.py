"""dspolicy.learn.modelio: JSON model files, class-agnostic; docs/method.md, section 2.7.

The fitted models are the quick fits on ``make_synthetic(d=3)`` data (K = 3,
d = 3): ``stable_synth3`` and a GMRDS fitted on the same demonstrations.
"""

import copy
import json

import numpy as np
import pytest

from dspolicy import GMRDS, StableDS
from dspolicy.exceptions import DSPolicyError, ModelFileError
from dspolicy.learn.modelio import (
    FORMAT,
    FORMAT_VERSION,
    load_model,
    model_classes,
    model_from_dict,
    model_to_dict,
)

ARRAYS = ("priors_", "means_x_", "covariances_x_", "A_", "b_", "attractor_", "velocity_covariances_")
K, D = 3, 3


class RegisteredForThisTest(GMRDS):
    """A model class defined outside dspolicy: it registers itself by subclassing."""


@pytest.fixture(scope="module")
def gmr_synth3(synth3_demos):
    return GMRDS(K, random_state=0).fit(synth3_demos)


@pytest.fixture(scope="module")
def models(stable_synth3, gmr_synth3):
    return {"StableDS": stable_synth3, "GMRDS": gmr_synth3}


@pytest.fixture(scope="module")
def saved(tmp_path_factory, models):
    """Paths of the two fitted models, saved once."""
    d = tmp_path_factory.mktemp("models")
    paths = {"StableDS": d / "stable.json", "GMRDS": d / "gmr.json"}
    for name, p in paths.items():
        models[name].save(p)
    return paths


@pytest.fixture(scope="module")
def docs(saved):
    return {k: json.loads(p.read_text()) for k, p in saved.items()}


def _write(tmp_path, doc, name="m.json"):
    p = tmp_path / name
    p.write_text(json.dumps(doc))
    return p


def schur_Q(doc):
    """``S^vv - S^vx (S^xx)^-1 S^xv`` of a file's stored joint GMM, computed here."""
    C = np.asarray(doc["state"]["covariances"])
    return np.stack([C[k, D:, D:] - C[k, D:, :D] @ np.linalg.inv(C[k, :D, :D]) @ C[k, :D, D:]
                     for k in range(len(C))])


# --------------------------------------------------------------------------
# round trip
# --------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["StableDS", "GMRDS"])
def test_round_trip_predicts_identically(name, saved, models, synth3_demos):
    original = models[name]
    cls = type(original)
    X, _ = synth3_demos.stacked()
    x0 = synth3_demos.positions[:, 0]
    for loaded in (load_model(saved[name]), cls.load(saved[name])):
        assert type(loaded) is cls
        assert loaded.get_params() == original.get_params()
        for attr in ARRAYS:
            np.testing.assert_array_equal(getattr(loaded, attr), getattr(original, attr), err_msg=attr)
        # the derived joint GMM: the same arrays, but a fitted A_ may have another memory layout than a
        # loaded one, and einsum's summation order follows it (last-bit differences)
        np.testing.assert_allclose(loaded.means_, original.means_, rtol=1e-15, atol=1e-16)
        np.testing.assert_allclose(loaded.covariances_, original.covariances_, rtol=1e-15, atol=1e-17)
        np.testing.assert_array_equal(loaded.predict(X), original.predict(X))
        np.testing.assert_array_equal(loaded.simulate(x0, dt=0.01, n_steps=50),
                                      original.simulate(x0, dt=0.01, n_steps=50))
        assert loaded.check_stability() == original.check_stability()


def test_stable_round_trip_keeps_fit_information(saved, stable_synth3):
    loaded = StableDS.load(saved["StableDS"])
    assert loaded.eps_ == stable_synth3.eps_
    assert loaded.objective_value_ == stable_synth3.objective_value_
    assert loaded.fit_info_ == stable_synth3.fit_info_


@pytest.mark.parametrize("name", ["StableDS", "GMRDS"])
def test_file_layout(name, docs, models):
    doc, model = docs[name], models[name]
    assert doc["format"] == FORMAT == "dspolicy-model"
    assert FORMAT_VERSION == 3 and doc["format_version"] == 1  # 2 only with speed_A, 3 with lyapunov_matrix
    assert "speed_A" not in doc
    assert doc["class"] == name
    assert (doc["n_dims"], doc["n_components"]) == (D, K)
    assert doc["params"] == model.get_params()
    for field in ("priors", "means_x", "covariances_x", "A", "b", "attractor"):
        assert doc[field] == getattr(model, field + "_").tolist(), field
    state = doc["state"]
    assert state["velocity_covariances"] == model.velocity_covariances_.tolist()
    assert state["means"] == model.means_.tolist()
    assert state["covariances"] == model.covariances_.tolist()
    if name == "StableDS":
        assert state["eps"] == model.eps_
        assert state["objective_value"] == model.objective_value_
        assert state["fit_info"] == model.fit_info_


def test_model_to_dict_from_dict_round_trip(stable_synth3):
    doc = json.loads(json.dumps(model_to_dict(stable_synth3)))
    m = model_from_dict(doc)
    np.testing.assert_array_equal(m.A_, stable_synth3.A_)
    np.testing.assert_array_equal(m.velocity_covariances_, stable_synth3.velocity_covariances_)


def test_save_overwrites_and_leaves_no_temporary(tmp_path, models):
    p = tmp_path / "m.json"
    models["GMRDS"].save(p)
    models["StableDS"].save(p)
    assert isinstance(load_model(p), StableDS)
    assert sorted(x.name for x in tmp_path.iterdir()) == ["m.json"]


def test_save_unfitted_raises(tmp_path):
    with pytest.raises(RuntimeError, match="not fitted"):
        StableDS().save(tmp_path / "m.json")
    assert not (tmp_path / "m.json").exists()


# --------------------------------------------------------------------------
# class-agnostic: registration
# --------------------------------------------------------------------------


def test_classes_register_themselves():
    classes = model_classes()
    assert classes["StableDS"] is StableDS and classes["GMRDS"] is GMRDS
    assert classes["RegisteredForThisTest"] is RegisteredForThisTest
    classes.pop("GMRDS")  # a copy: the registry itself is untouched
    assert model_classes()["GMRDS"] is GMRDS


def test_a_new_class_saves_and_loads(tmp_path, gmr_synth3, synth3_demos):
    m = RegisteredForThisTest.from_arrays(gmr_synth3.priors_, gmr_synth3.means_x_, gmr_synth3.covariances_x_,
                                          gmr_synth3.A_, gmr_synth3.attractor_, b=gmr_synth3.b_,
                                          velocity_covariances=gmr_synth3.velocity_covariances_)
    m.save(tmp_path / "new.json")
    assert json.loads((tmp_path / "new.json").read_text())["class"] == "RegisteredForThisTest"
    loaded = load_model(tmp_path / "new.json")
    assert type(loaded) is RegisteredForThisTest
    X, _ = synth3_demos.stacked()
    np.testing.assert_array_equal(loaded.predict(X), gmr_synth3.predict(X))
    # a GMRDS file is not one of these
    with pytest.raises(ModelFileError, match="GMRDS, not a RegisteredForThisTest"):
        RegisteredForThisTest.load(_write(tmp_path, model_to_dict(gmr_synth3)))


# --------------------------------------------------------------------------
# the velocity covariances, and older files without them
# --------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["StableDS", "GMRDS"])
def test_file_without_velocity_covariances_uses_the_schur_complement(tmp_path, docs, models, name):
    doc = copy.deepcopy(docs[name])
    del doc["state"]["velocity_covariances"]  # a file written before Q_k was stored
    loaded = load_model(_write(tmp_path, doc))
    np.testing.assert_allclose(loaded.velocity_covariances_, schur_Q(doc), rtol=1e-9, atol=1e-15)
    # which is the original Q_k (the stored joint GMM was derived from it), up to round-off
    Q = models[name].velocity_covariances_
    np.testing.assert_allclose(loaded.velocity_covariances_, Q, rtol=1e-6, atol=1e-9 * np.abs(Q).max())
    X = np.asarray(doc["means_x"])
    np.testing.assert_array_equal(loaded.predict(X), models[name].predict(X))  # the DS itself is unchanged


def test_old_file_reads_Q_from_its_own_joint_gmm(tmp_path, docs):
    # an old file whose joint GMM has Q_k' = Q_k + I: the loaded Q comes from the file, not from a default
    doc = copy.deepcopy(docs["GMRDS"])
    del doc["state"]["velocity_covariances"]
    C = np.asarray(doc["state"]["covariances"])
    C[:, D:, D:] += np.eye(D)
    doc["state"]["covariances"] = C.tolist()
    loaded = load_model(_write(tmp_path, doc))
    Q_file = schur_Q(doc)
    np.testing.assert_allclose(loaded.velocity_covariances_, Q_file, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(np.diagonal(Q_file, axis1=1, axis2=2), np.diagonal(
        np.asarray(docs["GMRDS"]["state"]["velocity_covariances"]), axis1=1, axis2=2) + 1.0, rtol=1e-8)


def test_bad_velocity_covariances_are_refused(tmp_path, docs):
    doc = copy.deepcopy(docs["GMRDS"])
    doc["state"]["velocity_covariances"] = doc["state"]["velocity_covariances"][:2]
    with pytest.raises(ModelFileError, match="velocity_covariances"):
        load_model(_write(tmp_path, doc))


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
    with pytest.raises(ModelFileError, match="corrupt model file"):
        load_model(p)


def test_missing_file(tmp_path):
    with pytest.raises(ModelFileError, match="no such model file"):
        load_model(tmp_path / "does-not-exist.json")
    with pytest.raises(ModelFileError, match="no such model file"):
        StableDS.load(tmp_path / "does-not-exist.json")


def test_directory_instead_of_file(tmp_path):
    # an unreadable path is an input problem too: ModelFileError (a ValueError), not OSError
    with pytest.raises(ModelFileError, match="cannot read model file"):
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


@pytest.mark.parametrize("version", [4, 0, "1", None, True])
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
    with pytest.raises(ModelFileError, match="bad 'state' section"):
        load_model(_write(tmp_path, doc))


@pytest.mark.parametrize("field, edit", [
    ("A", lambda a: a[:-1]),                         # K - 1 matrices
    ("A", lambda a: [row[:1] for row in a]),         # (K, 1, d)
    ("b", lambda b: b[0]),                           # (d,)
    ("priors", lambda p: p + [0.0]),                 # K + 1
    ("attractor", lambda x: x + [0.0]),              # d + 1
    ("covariances_x", lambda c: [[r[:1] for r in m] for m in c]),
    ("means_x", lambda m: [[1.0, 2.0, 3.0], [3.0]] + m[2:]),  # ragged
])
def test_wrong_shape(tmp_path, docs, field, edit):
    doc = copy.deepcopy(docs["StableDS"])
    doc[field] = edit(doc[field])
    with pytest.raises(ModelFileError, match=field):
        load_model(_write(tmp_path, doc))


def test_n_dims_inconsistent_with_arrays(tmp_path, docs):
    doc = copy.deepcopy(docs["GMRDS"])
    doc["n_dims"] = 2
    with pytest.raises(ModelFileError, match="shape"):
        load_model(_write(tmp_path, doc))


def test_non_numeric_field(tmp_path, docs):
    doc = copy.deepcopy(docs["GMRDS"])
    doc["b"] = [["a", "b", "c"]] * K
    with pytest.raises(ModelFileError, match="'b' is not a numeric array"):
        load_model(_write(tmp_path, doc))


@pytest.mark.parametrize("name", ["StableDS", "GMRDS"])
@pytest.mark.parametrize("field, index", [("b", (0, 0)), ("A", (1, 0, 1)), ("priors", (2,)),
                                          ("attractor", (0,)), ("means_x", (2, 1))])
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
    doc["covariances_x"][2] = [[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]]  # eigenvalues 3, 1, -1
    with pytest.raises(ModelFileError, match="positive definite"):
        load_model(_write(tmp_path, doc))


@pytest.mark.parametrize("priors", [[1.5, 0.5, -1.0], [0.1] * 3], ids=["negative", "sum"])
def test_bad_priors(tmp_path, docs, priors):
    doc = copy.deepcopy(docs["GMRDS"])
    doc["priors"] = priors
    with pytest.raises(ModelFileError, match="priors must be non-negative and sum to 1"):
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
    doc["A"] = [np.eye(D).tolist()] * K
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
    eps = doc["state"]["eps"]
    A = -0.25 * eps * np.eye(D)
    xg = np.asarray(doc["attractor"])
    doc["A"] = [A.tolist()] * K
    doc["b"] = [(-A @ xg).tolist()] * K
    assert np.linalg.eigvalsh(A + A.T)[-1] == pytest.approx(-0.5 * eps)  # stable without the margin
    with pytest.raises(ModelFileError, match="stability condition"):
        load_model(_write(tmp_path, doc))
    doc["state"]["eps"] = 0.25 * eps  # with the smaller margin recorded, the same A loads
    assert load_model(_write(tmp_path, doc, "smaller.json")).eps_ == 0.25 * eps


def test_unstable_gmrds_file_loads(tmp_path):
    # GMRDS makes no stability promise: an unstable one (A = I, judged here) saves and loads
    A = np.stack([np.eye(2), 0.5 * np.eye(2)])
    m = GMRDS.from_arrays([0.5, 0.5], [[0.0, 0.0], [1.0, 1.0]], [np.eye(2)] * 2, A, [0.0, 0.0],
                          b=[[0.0, 0.0], [1.0, 0.0]])
    assert np.linalg.eigvalsh(A + np.swapaxes(A, 1, 2)).max() > 0
    m.save(tmp_path / "u.json")
    loaded = load_model(tmp_path / "u.json")
    assert isinstance(loaded, GMRDS)
    np.testing.assert_array_equal(loaded.A_, A)


def test_load_wrong_class(saved):
    with pytest.raises(ModelFileError, match="GMRDS, not a StableDS"):
        StableDS.load(saved["GMRDS"])
    with pytest.raises(ModelFileError, match="StableDS, not a GMRDS"):
        GMRDS.load(saved["StableDS"])


# --------------------------------------------------------------------------
# every error: one line, starting with the file, naming the field
# --------------------------------------------------------------------------


def _load_error(path):
    with pytest.raises(ModelFileError) as err:
        load_model(path)
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith(f"{path}: "), msg
    return msg


@pytest.mark.parametrize("name", ["StableDS", "GMRDS"])
@pytest.mark.parametrize("field", ["priors", "A", "n_dims", "n_components", "state"])
def test_missing_field_names_the_file_and_the_field(tmp_path, docs, name, field):
    doc = copy.deepcopy(docs[name])
    del doc[field]
    path = _write(tmp_path, doc)
    assert f"missing field '{field}'" in _load_error(path)


@pytest.mark.parametrize("name", ["StableDS", "GMRDS"])
def test_missing_state_field_names_it(tmp_path, docs, name):
    # neither Q_k nor (an older file) the joint GMM it would be computed from: a KeyError before
    doc = copy.deepcopy(docs[name])
    del doc["state"]["velocity_covariances"]
    del doc["state"]["covariances"]
    msg = _load_error(_write(tmp_path, doc))
    assert "missing field 'state.velocity_covariances'" in msg and "'state.covariances'" in msg


@pytest.mark.parametrize("field, value, needle", [
    ("n_dims", "3", "field 'n_dims' must be an integer >= 1, got '3'"),
    ("n_components", 2.5, "field 'n_components' must be an integer >= 1, got 2.5"),
    ("n_dims", True, "field 'n_dims' must be an integer >= 1, got True"),
    ("n_components", 0, "field 'n_components' must be an integer >= 1, got 0"),
    ("A", {"a": 1}, "field 'A' is not a numeric array"),
    ("b", None, "field 'b' has shape (), expected (3, 3)"),
    ("priors", [1e400, 0, 0], "'priors' contains NaN or inf"),
    ("state", [1, 2], "'state' must be an object"),
])
def test_field_of_the_wrong_type_names_the_file_and_the_field(tmp_path, docs, field, value, needle):
    doc = copy.deepcopy(docs["GMRDS"])
    doc[field] = value
    assert needle in _load_error(_write(tmp_path, doc))


@pytest.mark.parametrize("key, value, needle", [
    ("velocity_covariances", "abc", "field 'state.velocity_covariances' is not a numeric array"),
    ("velocity_covariances", [[1.0]], "field 'state.velocity_covariances' has shape (1, 1), expected (3, 3, 3)"),
])
def test_state_field_of_the_wrong_type_names_it(tmp_path, docs, key, value, needle):
    doc = copy.deepcopy(docs["StableDS"])
    doc["state"][key] = value
    assert needle in _load_error(_write(tmp_path, doc))


def test_corrupt_files_name_the_file_in_one_line(tmp_path, saved):
    p = tmp_path / "m.json"
    p.write_text(saved["GMRDS"].read_text()[:500])
    assert "corrupt model file (not valid JSON (line " in _load_error(p)
    p.write_bytes(b'{"format": "caf\xe9"}')
    assert _load_error(p) == f"{p}: corrupt model file (not UTF-8 text (byte 0xe9 at offset 15))"
    p.write_text("[" * 100000 + "]" * 100000)  # a RecursionError of json before
    assert "corrupt model file (nested too deeply" in _load_error(p)


@pytest.mark.parametrize("name, content", [("demos.csv", b"demo,t,x1,x2\n0,0,1,2\n"), ("demos.npz", b"PK\x03\x04\x00\xff")])
def test_loading_demonstrations_as_a_model_says_what_they_are(tmp_path, name, content):
    p = tmp_path / name
    p.write_bytes(content)
    with pytest.raises(ModelFileError, match=rf"demos\.{name[-3:]}: demonstrations, not a model file; fit a model on "
                                             rf"them first \(dspolicy fit --data .*{name}\)"):
        load_model(p)
