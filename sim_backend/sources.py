"""Force sources of a run: the open-loop `ForceTrace`, and how any source is packed for the kernel.

A closed-loop source (`sim_backend.subjects.VirtualSubject`) packs itself the same way
(``kernel_source()``), so the runs take any object that does.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from . import kernel

__all__ = ["ForceTrace", "kernel_source_of"]

_N_SUBJECT = len(kernel.SUBJECT_FIELDS)
_EMPTY_SP = np.zeros(_N_SUBJECT, dtype=np.float64)


class ForceTrace:
    """A recorded or synthetic load-force trace, open loop.

    Step k uses ``samples[k]``; past the end the force is 0.

    Parameters
    ----------
    samples : array_like
        Force samples at ``t_k = k * dt``, N.

    Raises
    ------
    ValueError
        If ``samples`` is not one-dimensional or holds non-finite values.
    """

    def __init__(self, samples: Iterable[float]):
        arr = np.ascontiguousarray(np.asarray(samples, dtype=np.float64))
        if arr.ndim != 1:
            raise ValueError("samples must be one-dimensional")
        if not np.all(np.isfinite(arr)):
            raise ValueError("samples must be finite")
        self.samples = arr
        self.samples.setflags(write=False)

    def __len__(self) -> int:
        return self.samples.shape[0]

    def __repr__(self) -> str:
        return f"ForceTrace(<{len(self)} samples>)"

    def kernel_source(self) -> tuple[int, np.ndarray, np.ndarray]:
        """Pack the source for the compiled kernel.

        Returns
        -------
        tuple
            ``(mode=0, samples, unused subject vector)``.
        """
        return 0, self.samples, _EMPTY_SP


def kernel_source_of(source) -> tuple[int, np.ndarray, np.ndarray]:
    """Pack a force source for the compiled kernel.

    Parameters
    ----------
    source : ForceTrace, VirtualSubject or array_like
        A source with ``kernel_source()``; an array is wrapped in a `ForceTrace`.

    Returns
    -------
    tuple
        ``(mode, force samples, subject vector)``.

    Raises
    ------
    TypeError
        If the source cannot be packed.
    """
    if isinstance(source, (list, tuple, np.ndarray)):
        source = ForceTrace(source)
    try:
        return source.kernel_source()
    except AttributeError:
        raise TypeError(f"source must be a ForceTrace or a VirtualSubject, got {type(source).__name__}") from None
