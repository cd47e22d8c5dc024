"""The seam between the engine and a method: what a method provides to be run.

A *method* runs one modality's pipeline over one session. The engine (the
season run, a Dask unit, the notebook API and the bench) drives every method
the same way, through :class:`Method` and the one batch loop :func:`iter_steps`:

1. ``prepare(saved)`` once: session-level parameters (the side hue band, the
   depth session's measured row) estimated from sampled frames, or restored
   from a checkpoint; returns them as arrays for the checkpoint.
2. ``init_state()``, then ``step(state, batch)`` per fixed-shape batch (a
   jitted pipeline call): new state and per-frame arrays (``frame_layout()``).
3. ``plot_results(parts, plot_index)`` once the frames are done: per-plot
   height samples with their QA flags, and what the aggregation found.

A method holds no season-sized data, and nothing a call computes is read back
later from an attribute: every result is returned. Design notes: docs/architecture.md.
"""
from __future__ import annotations

import time
from typing import Iterable, Iterator, Mapping, NamedTuple, Protocol

import numpy as np

#: per-frame output name -> (per-frame shape, dtype) of a method's step
FrameLayout = Mapping[str, tuple[tuple[int, ...], type]]


class PlotSamples(NamedTuple):
    """Height samples of one plot and method (plant_count None if not counted).

    ``mean_m`` is the method's own estimate of the plot mean where it is not
    the samples' mean (the depth methods' censored means, which also account
    for the plants hidden in the profile: ``DepthConfig.frames_mean`` and
    ``registered_mean``); None = the mean of ``samples``. ``qa_flags``: the
    names (:data:`cropheight_jax.engine.qa.FLAGS`) of the reasons why the row's
    number may be wrong, empty when nothing is suspect.
    """
    plot: int
    method: str
    samples: np.ndarray
    plant_count: int | None
    mean_m: float | None = None
    qa_flags: tuple[str, ...] = ()


class PlotResults(NamedTuple):
    """What :meth:`Method.plot_results` returns.

    Attributes:
      samples: one :class:`PlotSamples` per plot and method name, plots ascending.
      info: what the aggregation found, for ``run.json`` (e.g. the registered
        estimator the depth plots used); may be empty.
    """
    samples: list[PlotSamples]
    info: dict


class Truth(NamedTuple):
    """A session's ground truth where the file has it (synthetic fields); empty dicts otherwise.

    Attributes:
      means: plot index -> true mean height (m).
      counts: plot index -> true plant count (depth sessions only).
    """
    means: dict[int, float]
    counts: dict[int, int]


class Method(Protocol):
    """What the engine needs of a method (the runners in :mod:`cropheight_jax.engine.runners`).

    Attributes:
      modality: the session modality it runs (``"side_rgb"``, ``"depth"``).
      methods: the names of the table rows it gives per plot (``"color"``;
        ``"frames"``, ``"registered"``).
      session: the session it runs on.
      sharding: the batch placement over several local devices, None on one device.
    """
    modality: str
    methods: tuple[str, ...]
    session: object
    sharding: object | None

    def min_frame_shape(self) -> tuple[int, int] | None:
        """The smallest (H, W) frame the pipeline accepts under its config; None: any."""

    def prepare(self, saved: Mapping[str, np.ndarray] | None) -> dict[str, np.ndarray]:
        """Estimates the session's parameters (``saved is None``) or restores them from a
        checkpoint's arrays; returns them as arrays to store with every checkpoint."""

    def describe(self) -> dict:
        """The session's parameters, as ``run.json`` records them (after :meth:`prepare`)."""

    def init_state(self) -> tuple:
        """The pipeline's initial state (a NamedTuple of arrays)."""

    def step(self, state: tuple, batch) -> tuple[tuple, dict[str, np.ndarray]]:
        """One batch (:class:`cropheight_jax.io.season.Batch`): the new state and
        the per-frame arrays of its ``batch.count`` real frames (``frame_layout()``)."""

    def frame_layout(self) -> FrameLayout:
        """Every per-frame array :meth:`step` returns: name -> (per-frame shape, dtype)."""

    def missing(self, arrays: Mapping[str, np.ndarray]) -> np.ndarray:
        """(N,) bool: the frames of ``arrays`` (a step's or part's output) without a height."""

    def plot_results(self, parts: Iterable[Mapping[str, np.ndarray]],
                     plot_index: np.ndarray) -> PlotResults:
        """Per-plot samples from the session's per-frame arrays (``parts`` in frame
        order, covering the session; ``plot_index`` (N,) the session's)."""

    def truth(self, plot_index: np.ndarray) -> Truth:
        """The session's truth per plot, where the file has it."""


class Step(NamedTuple):
    """One batch through a method (what :func:`iter_steps` yields).

    Attributes:
      batch: the batch read (``batch.start``, ``batch.count``, ...).
      state: the pipeline state after it.
      arrays: per-frame arrays of the batch's real frames.
      seconds: wall time of the step call (the first one includes compilation).
    """
    batch: object
    state: tuple
    arrays: dict[str, np.ndarray]
    seconds: float


def iter_steps(session, method: Method, state: tuple, *, batch_size: int, start: int = 0,
               stop: int | None = None, prefetch: int = 2) -> Iterator[Step]:
    """The one batch loop: runs ``method`` over frames ``[start, stop)`` of ``session``.

    Args:
      session: a :class:`cropheight_jax.io.season.Session`.
      method: a prepared method of that session.
      state: the state to start from (``method.init_state()`` or a checkpoint's).
      batch_size: frames per jitted call.
      start, stop: frame range (``stop`` None: to the end).
      prefetch: batches read ahead by the reader thread.
    Yields:
      :class:`Step` per batch, in frame order.
    """
    for batch in session.iter_batches(batch_size, start=start, stop=stop, prefetch=prefetch):
        t = time.perf_counter()
        state, arrays = method.step(state, batch)
        yield Step(batch, state, arrays, time.perf_counter() - t)


class StepTimes:
    """Compile and steady-state step time of a loop: the first step counts as compilation."""

    def __init__(self):
        self.compile_s = 0.0
        self.steady_s = 0.0
        self.steady_frames = 0
        self._first = True

    def add(self, step: Step) -> None:
        if self._first:
            self.compile_s, self._first = step.seconds, False
        else:
            self.steady_s += step.seconds
            self.steady_frames += step.batch.count

    @property
    def steady_fps(self) -> float:
        return self.steady_frames / self.steady_s if self.steady_s > 0 else float("nan")


def concat_arrays(chunks: Iterable[Mapping[str, np.ndarray]],
                  layout: FrameLayout | None = None) -> dict[str, np.ndarray]:
    """Per-frame arrays of consecutive steps joined along the frame axis (with
    ``layout``, names no chunk has are empty arrays of their shape and dtype)."""
    out: dict[str, list] = {}
    for c in chunks:
        for k, v in c.items():
            out.setdefault(k, []).append(v)
    joined = {k: np.concatenate(v) for k, v in out.items()}
    if layout is None:
        return joined
    return {k: joined[k] if k in joined else np.zeros((0,) + tuple(shape), dtype)
            for k, (shape, dtype) in layout.items()}
