"""Errors and warnings raised by dspolicy.

Every input problem is a :class:`ValueError` subclass, so that callers can
catch one type, and the command line can turn it into a one-line message
with exit status 2.
"""


class DSPolicyError(ValueError):
    """Base class of dspolicy's input errors."""


class FileFormatError(DSPolicyError):
    """A file that cannot be parsed: not UTF-8, not valid JSON, nested too deeply, or of the wrong shape.

    Attributes
    ----------
    path : str
        The file (or a description of where the text came from).
    reason : str
        What is wrong, without the path (``"not valid JSON (line 3, column 7: Expecting value)"``);
        the message is ``f"{path}: {reason}"``, one line.
    """

    def __init__(self, path, reason):
        super().__init__(f"{path}: {reason}")
        self.path = path
        self.reason = reason

    def __reduce__(self):
        return type(self), (self.path, self.reason)


class DataError(DSPolicyError):
    """Demonstrations that cannot be used (NaN, too short, bad file, ...)."""


class ModelFileError(DSPolicyError):
    """A model file that is corrupt, truncated, or of an unknown version."""


class NotFittedError(RuntimeError, AttributeError):
    """A model used before ``fit`` (or ``from_arrays``/``load_model``).

    Not an input error: it is a :class:`RuntimeError`, and also an
    :class:`AttributeError` (as scikit-learn's ``NotFittedError`` is), so
    that ``hasattr(model, "means_")`` is False on an unfitted model.
    """


class OutlierDemoWarning(UserWarning):
    """A demonstration ends far from where the others end."""


class NoisyVelocityWarning(UserWarning):
    """The velocities of demonstrations look like noise (:mod:`dspolicy.data.quality`)."""


class LongDemonstrationWarning(UserWarning):
    """A fit on all of many samples, where ``max_samples`` would be many times faster
    (:class:`~dspolicy.learn.stable.StableDS`)."""
