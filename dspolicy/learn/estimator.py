"""scikit-learn's estimator conventions for the models: parameters, ``clone``, a score.

:class:`Estimator` gives :class:`~dspolicy.learn.mixture.MixtureDS` (and so
``GMRDS`` and ``StableDS``) what ``sklearn.base.clone``, ``GridSearchCV``
and ``cross_val_score`` use, without depending on scikit-learn:

- ``get_params`` / ``set_params``: the constructor's arguments, read from
  its signature; the constructor stores each one unchanged;
- ``score(X, Xdot)``: the ``R^2`` of the predicted velocities, the score of
  a scikit-learn regressor with ``d`` outputs;
- a ``repr`` that lists the parameters;
- ``__sklearn_tags__``, which scikit-learn 1.6 and later ask of an
  estimator: a regressor with several outputs.  Only scikit-learn calls it,
  so it imports scikit-learn there; dspolicy does not depend on it.
"""

from __future__ import annotations

import inspect

import numpy as np

from ..exceptions import DataError

__all__ = ["Estimator"]


class Estimator:
    """The conventions; the subclass provides ``__init__`` (parameters only), ``_as_points`` and ``predict``."""

    def get_params(self, deep=True):
        """Constructor arguments, as in scikit-learn (``deep`` is accepted and ignored: no nested estimators)."""
        names = [p for p in inspect.signature(type(self).__init__).parameters if p != "self"]
        return {n: getattr(self, n) for n in names}

    def set_params(self, **params):
        """Set constructor arguments (scikit-learn's ``clone`` and ``GridSearchCV`` use it)."""
        valid = self.get_params()
        for key, value in params.items():
            if key not in valid:
                raise ValueError(f"invalid parameter {key!r} for {type(self).__name__}; valid: {sorted(valid)}")
            setattr(self, key, self._checked_param(key, value))
        return self

    def _checked_param(self, key, value):
        """``value`` for parameter ``key``, checked (a subclass refuses what it cannot use); here as given."""
        return value

    def __repr__(self):
        args = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items())
        return f"{type(self).__name__}({args})"

    def score(self, X, Xdot):
        """The coefficient of determination ``R^2`` of the predicted velocities.

        scikit-learn's score of a regressor with ``d`` outputs (uniform
        average), so that ``GridSearchCV`` and ``cross_val_score`` can rank
        models: per output ``j``,
        ``R^2_j = 1 - sum_n (xdot_nj - f_j(x_n))^2 / sum_n (xdot_nj - mean_j)^2``
        (1 for a perfect output of zero variance, else 0 there), and the
        score is their mean.  Higher is better; 1 is perfect.

        Parameters
        ----------
        X : array, shape (n, d)
        Xdot : array, shape (n, d)

        Returns
        -------
        float
        """
        X = self._as_points(X)
        Xdot = np.asarray(Xdot, dtype=float)
        Xdot = Xdot[None] if Xdot.ndim == 1 else Xdot
        if Xdot.shape != X.shape or not np.all(np.isfinite(Xdot)):
            raise DataError(f"Xdot must be finite and have the shape of X, {X.shape}; got {Xdot.shape}")
        residual = np.sum((Xdot - self.predict(X)) ** 2, axis=0)
        total = np.sum((Xdot - Xdot.mean(axis=0)) ** 2, axis=0)
        safe = np.where(total > 0, total, 1.0)
        r2 = np.where(total > 0, 1.0 - residual / safe, np.where(residual == 0, 1.0, 0.0))
        return float(np.mean(r2))

    def __sklearn_tags__(self):
        """scikit-learn's tags (1.6 and later): a regressor of ``d`` outputs, ``y = Xdot`` required."""
        from sklearn.utils import RegressorTags, Tags, TargetTags

        return Tags(estimator_type="regressor", regressor_tags=RegressorTags(),
                    target_tags=TargetTags(required=True, multi_output=True, single_output=False))
