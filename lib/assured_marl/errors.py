"""The library's user errors: each is one line naming the file, the field and the value.

They live apart from the code that raises them so that the command line can catch them
without importing Storm, SciPy or pandas: a refused argument answers in a fraction of a second.
"""

from __future__ import annotations


class UsageError(ValueError):
    """A bad argument, named by its flag (one line)."""


class SizeError(ValueError):
    """A run above a size limit (one line, naming the flag that raises the limit)."""


class DomainError(ValueError):
    """A domain file (or an override) that cannot be used; the message is one line."""


class CheckError(ValueError):
    """A property that Storm cannot parse or check; the message is one line."""


class OutputError(ValueError):
    """An output path that would lose something the user owns (one line)."""


class MaskError(ValueError):
    """A mask file that does not fit the model (one line)."""


class PolicyError(ValueError):
    """A policy file that does not fit the model (one line)."""


class MaskFileError(ValueError):
    """A mask file that does not fit the domain (one line naming the file, field and value)."""


class SynthesisError(ValueError):
    """Bad synthesis input (one line)."""


class CalibrationError(ValueError):
    """A calibration file that is malformed or does not fit the domain (one line)."""
