"""The low level: learning a stable GMR dynamical system from demonstrations (docs/method.md, section 2).

==========================  ================================================
``gmm``                     Gaussian mixtures fitted by EM, paper (2)-(3)
``field``                   the weights ``w_k(x)`` and the field ``f(x)``,
                            (4)-(8), one implementation for NumPy and JAX
``stability``               condition (41), its tolerance, the stable chart,
                            the projection onto the stable set
``mixture``                 ``MixtureDS`` (predict, simulate, save), the
                            joint GMM, the EM baseline ``GMRDS``
``stable``                  ``StableDS``: the constrained fit (44)
``transforms``              ``with_goal`` (Fig. 13), ``scaled``
``modelio``                 model files (JSON)
``runtime``                 ``FieldRuntime``: ``f(x)`` for one state in NumPy,
                            for control loops (``model.runtime()``)
``export``                  LPV-DS YAML, ds-opt MAT (``dspolicy export``)
``fitdata``                 the inputs of ``fit``, the seed
``estimator``               scikit-learn's conventions: parameters, score
==========================  ================================================
"""

from .mixture import GMRDS, MixtureDS
from .modelio import load_model, save_model
from .stability import StabilityReport
from .stable import StableDS
from .transforms import scaled, with_goal

__all__ = ["GMRDS", "MixtureDS", "StableDS", "StabilityReport", "load_model", "save_model", "scaled",
           "with_goal"]
