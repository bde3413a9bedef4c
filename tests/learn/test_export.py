"""Exported models read back by readers written here from the formats' descriptions (docs/method.md, 2.10).

The readers know only the public layout of each format, not dspolicy's writer:

- LPV-DS YAML (the lpvDS C++ library, ds_motion_generator): keys ``K, M, Priors, Mu, Sigma, A,
  attractor``; ``Mu`` (M x K), ``Sigma`` and ``A`` (M x M x K) flattened column-major (MATLAB's
  ``X(:)``); the field ``sum_k gamma_k(x) A_k (x - attractor)`` with ``gamma_k`` the normalised
  ``Priors_k N(x; Mu_k, Sigma_k)`` (densities from the determinant and the inverse, as the library
  computes them, with its equal weights when their sum is below 1e-100).  The YAML is parsed here
  by a small parser for the flow lists it holds, which also checks that every number has the form
  that YAML 1.1 (PyYAML, rosparam) reads as a float.
- ds-opt MAT: ``ds_gmm.{Mu, Sigma, Priors}``, ``A_k``, ``b_k``, ``att`` (scipy.io reads the container);
  the field of ds-opt's ``lpv_ds``, ``sum_k gamma_k(x) (A_k x + b_k)``.

Each recomputes ``f(x)`` on random points near the data and must match ``predict`` to 1e-9 of the
size of the terms the field sums.
"""

import re

import numpy as np
import pytest
import scipy.io
from ds_models_support import random_model, term_scale

from dspolicy.learn import load_model
from dspolicy.learn.export import ExportError, export_model, lpvds_yaml

TOL = 1e-9
#: the float of YAML 1.1 (yaml.org/type/float.html), without the sexagesimal and inf/nan forms
YAML11_FLOAT = re.compile(r"^[-+]?([0-9][0-9_]*)?\.[0-9.]*([eE][-+][0-9]+)?$")


# --- the independent readers ------------------------------------------------------------------

def parse_yaml(text):
    """The mapping of ``key: value`` lines; values are flow lists of floats, quoted strings or floats."""
    doc = {}
    for line in text.splitlines():
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        key, sep, value = line.partition(": ")
        assert sep and re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", key), line
        value = value.strip()
        if value.startswith('"'):
            assert value.endswith('"'), line
            doc[key] = value[1:-1].replace('\\"', '"').replace("\\\\", "\\")
            continue
        items = value[1:-1].split(",") if value.startswith("[") else [value]
        assert value.startswith("[") == value.endswith("]"), line
        numbers = [item.strip() for item in items]
        assert all(YAML11_FLOAT.match(s) for s in numbers), (key, [s for s in numbers if not YAML11_FLOAT.match(s)])
        floats = [float(s) for s in numbers]
        doc[key] = floats if value.startswith("[") else floats[0]
    return doc


def gaussian_pdf(x, mu, sigma):
    diff = x - mu
    return np.exp(-0.5 * diff @ np.linalg.inv(sigma) @ diff) / np.sqrt((2 * np.pi) ** len(x) * np.linalg.det(sigma))


def gammas(x, priors, Mu, Sigma):
    K = len(priors)
    g = np.array([priors[k] * gaussian_pdf(x, Mu[:, k], Sigma[:, :, k]) for k in range(K)])
    return np.full(K, 1.0 / K) if g.sum() < 1e-100 else g / g.sum()


def lpvds_field(doc, X):
    """The lpvDS library's field from a parsed YAML document."""
    K, M = int(doc["K"]), int(doc["M"])
    assert len(doc["Priors"]) == K
    Mu = np.reshape(doc["Mu"], (M, K), order="F")
    Sigma = np.reshape(doc["Sigma"], (M, M, K), order="F")
    A = np.reshape(doc["A"], (M, M, K), order="F")
    att = np.array(doc["attractor"])
    out = []
    for x in X:
        g = gammas(x, doc["Priors"], Mu, Sigma)
        out.append(sum(g[k] * A[:, :, k] for k in range(K)) @ (x - att))
    return np.array(out)


def ds_opt_field(path, X):
    """ds-opt's lpv_ds(x, ds_gmm, A_k, b_k) from a MAT file."""
    mat = scipy.io.loadmat(path)
    gmm = mat["ds_gmm"]
    priors = np.ravel(gmm["Priors"][0, 0])
    K = priors.size
    M = int(np.asarray(mat["att"]).size)
    Mu = np.reshape(gmm["Mu"][0, 0], (M, K), order="F")
    Sigma = np.reshape(gmm["Sigma"][0, 0], (M, M, K), order="F")
    A = np.reshape(mat["A_k"], (M, M, K), order="F")
    b = np.reshape(mat["b_k"], (M, K), order="F")
    assert int(np.ravel(mat["constr_type"])[0]) == 0
    out = []
    for x in X:
        g = gammas(x, priors, Mu, Sigma)
        out.append(sum(g[k] * (A[:, :, k] @ x + b[:, k]) for k in range(K)))
    return np.array(out)


def near_points(model, seed, n=100):
    rng = np.random.default_rng(seed)
    return model.means_x_[rng.integers(model.n_components_, size=n)] + 0.3 * rng.normal(size=(n, model.n_dims_))


def assert_matches(model, got, X):
    err = np.linalg.norm(got - model.predict(X), axis=1)
    assert np.all(err <= TOL * term_scale(model, X)), err.max()


# --- the tests ------------------------------------------------------------------------------

@pytest.mark.parametrize("seed,K,d", [(0, 10, 3), (1, 1, 2), (2, 4, 1), (3, 6, 7)])
def test_lpvds_yaml_read_back(tmp_path, seed, K, d):
    model = random_model("stable", seed, K=K, d=d)
    path = export_model(model, tmp_path / "m.yml", "lpvds-yaml")
    doc = parse_yaml(open(path).read())
    assert doc["name"] == "m" and int(doc["M"]) == d
    X = near_points(model, seed)
    assert_matches(model, lpvds_field(doc, X), X)


@pytest.mark.parametrize("kind,seed,K,d", [("stable", 0, 10, 3), ("gmr", 1, 5, 3), ("gmr", 2, 1, 2),
                                           ("stable", 3, 3, 1)])
def test_ds_opt_mat_read_back(tmp_path, kind, seed, K, d):
    model = random_model(kind, seed, K=K, d=d)
    path = export_model(model, tmp_path / "m.mat", "mat", name="a policy")
    assert str(np.ravel(scipy.io.loadmat(path)["name"])[0]) == "a policy"
    X = near_points(model, seed)
    assert_matches(model, ds_opt_field(path, X), X)


def test_a_fitted_model_read_back(tmp_path, stable_synth3, synth3_demos):
    X = synth3_demos.stacked()[0][::5]
    doc = parse_yaml(lpvds_yaml(stable_synth3))
    assert_matches(stable_synth3, lpvds_field(doc, X), X)
    path = export_model(stable_synth3, tmp_path / "m.mat", "mat")
    assert_matches(stable_synth3, ds_opt_field(path, X), X)


def test_json_is_the_model_file(tmp_path):
    model = random_model("local", 4)
    path = export_model(model, tmp_path / "m.json", "json")
    again = load_model(path)
    X = near_points(model, 4)
    np.testing.assert_array_equal(again.predict(X), model.predict(X))


@pytest.mark.parametrize("kind", ["speed", "local"])
def test_the_speed_law_is_refused_or_dropped_on_request(tmp_path, kind):
    model = random_model(kind, 5)
    for fmt in ("lpvds-yaml", "mat"):
        with pytest.raises(ExportError, match=r"speed_A.*section 3\.10.*--drop-speed-law"):
            export_model(model, tmp_path / f"refused.{fmt}", fmt)
    assert not list(tmp_path.iterdir())
    X = near_points(model, 5)
    plain = model.with_arrays(speed_A=None)
    got = lpvds_field(parse_yaml(open(export_model(model, tmp_path / "m.yml", "lpvds-yaml",
                                                   drop_speed_law=True)).read()), X)
    assert_matches(plain, got, X)
    assert_matches(plain, ds_opt_field(export_model(model, tmp_path / "m.mat", "mat", drop_speed_law=True), X), X)
    # the same paths: the speed law's field is a positive multiple of the exported one
    f = model.predict(X)
    cos = np.sum(f * got, axis=1) / (np.linalg.norm(f, axis=1) * np.linalg.norm(got, axis=1))
    np.testing.assert_allclose(cos, 1.0, atol=1e-9)


def test_free_biases_are_refused_by_the_yaml_format(tmp_path):
    model = random_model("gmr", 6)
    with pytest.raises(ExportError, match=r"free biases.*--format mat"):
        export_model(model, tmp_path / "m.yml", "lpvds-yaml")
    assert not (tmp_path / "m.yml").exists()


def test_max_speed_is_refused_or_dropped_on_request(tmp_path):
    model = random_model("stable", 7).with_max_speed(0.25)
    X = near_points(model, 7)
    for fmt in ("lpvds-yaml", "mat"):
        with pytest.raises(ExportError, match=r"max_speed = 0.25.*--drop-max-speed"):
            export_model(model, tmp_path / f"m.{fmt}", fmt)
        assert not (tmp_path / f"m.{fmt}").exists()
    # dropped: the uncapped field, read back by the independent readers
    uncapped = model.with_max_speed(None)
    assert np.sum(np.linalg.norm(uncapped.predict(X), axis=1) > 0.25) > 10  # the cap is active at these points
    export_model(model, tmp_path / "m.yml", "lpvds-yaml", drop_max_speed=True)
    assert_matches(uncapped, lpvds_field(parse_yaml((tmp_path / "m.yml").read_text()), X), X)
    export_model(model, tmp_path / "m.mat", "mat", drop_max_speed=True)
    assert_matches(uncapped, ds_opt_field(tmp_path / "m.mat", X), X)
    # json keeps the cap
    export_model(model, tmp_path / "m.json", "json")
    assert load_model(tmp_path / "m.json").max_speed == 0.25


@pytest.mark.parametrize("fmt", ["lpvds-yaml", "mat", "json"])
def test_an_existing_file_is_never_overwritten(tmp_path, fmt):
    path = tmp_path / "taken"
    path.write_text("mine")
    with pytest.raises(FileExistsError, match="never overwrites"):
        export_model(random_model("stable", 8), path, fmt)
    assert path.read_text() == "mine"


def test_unknown_format_and_bad_name(tmp_path):
    with pytest.raises(ValueError, match="unknown export format 'csv'"):
        export_model(random_model("stable", 9), tmp_path / "m.csv", "csv")
    with pytest.raises(ExportError, match="name"):
        lpvds_yaml(random_model("stable", 9), name="two\nlines")
    doc = parse_yaml(lpvds_yaml(random_model("stable", 9), name='say "hi" \\ bye'))
    assert doc["name"] == 'say "hi" \\ bye'


def test_yaml_floats_have_a_decimal_point():
    model = random_model("stable", 10, K=2, d=2)
    model = model.with_arrays(attractor=np.array([1e-5, 3.0]))
    text = lpvds_yaml(model)
    assert "attractor: [1.0e-05, 3.0]" in text
    parse_yaml(text)  # every number is a YAML 1.1 float
