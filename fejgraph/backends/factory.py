"""Estimator variant -> back end: :func:`make_vo_backend` (VO) and :func:`make_vins_backend` (VINS), what the
studies and the real-data runs build their back ends with."""
from __future__ import annotations

from fejgraph.backends.measurements import CameraModel
from fejgraph.errors import FejgraphError
from fejgraph.variants import Variant

__all__ = ["BackendError", "BATCH_BACKENDS", "make_vo_backend", "resolve_batch_backend", "check_vo_backends",
           "check_vo_options", "make_vins_backend"]

#: what BATCH runs on in VO (:func:`make_vo_backend`)
BATCH_BACKENDS = ("lm", "isam2", "smoother")


class BackendError(FejgraphError, ValueError):
    """A back end cannot be built as asked (unknown option, GTSAM's back ends unavailable)."""


def _gtsam_vo():
    """:mod:`fejgraph.backends.gtsam_vo`, or a :class:`BackendError` saying why it is unusable."""
    try:
        import fejgraph.backends.gtsam_vo as mod
    except ImportError as exc:
        raise BackendError(f"the GTSAM back ends (fejgraph.backends.gtsam_vo) cannot be imported: {exc}") from exc
    missing = [n for n in ("LockBatchBackend", "LockIncrementalBackend", "Isam2BatchBackend") if not hasattr(mod, n)]
    if missing:
        raise BackendError(f"fejgraph.backends.gtsam_vo lacks {', '.join(missing)} (incomplete installation)")
    return mod


def resolve_batch_backend(batch_backend: str = "lm") -> str:
    """``batch_backend`` if it names a BATCH back end (:data:`BATCH_BACKENDS`), else :class:`BackendError`;
    ``"lm"`` and ``"isam2"`` also need :mod:`fejgraph.backends.gtsam_vo` (:class:`BackendError` saying why
    it cannot be imported)."""
    if batch_backend not in BATCH_BACKENDS:
        raise BackendError(f"batch_backend must be one of {BATCH_BACKENDS}, got {batch_backend!r}")
    if batch_backend != "smoother":
        _gtsam_vo()
    return batch_backend


def check_vo_backends(variants, batch_backend: str = "lm") -> str:
    """Before a study runs: the checked ``batch_backend`` (:func:`resolve_batch_backend`), and a :class:`BackendError` now, not once per run, if a variant needs
    :mod:`fejgraph.backends.gtsam_vo` and it cannot be imported."""
    vs = [v if isinstance(v, Variant) else Variant.parse(str(v)) for v in variants]
    batch = resolve_batch_backend(batch_backend)
    if any(v in (Variant.LOCK_BATCH, Variant.LOCK_INCREMENTAL) for v in vs):
        _gtsam_vo()
    return batch


def check_vo_options(fixed_definition: str, landmark_exit: str) -> None:
    """Raise :class:`BackendError` for an unknown FIXED definition or landmark-exit rule."""
    from fejgraph.backends.vo_fixed import FIXED_DEFINITIONS
    from fejgraph.backends.vo_landmark_exit import LANDMARK_EXITS

    try:
        FIXED_DEFINITIONS.check(fixed_definition)
        LANDMARK_EXITS.check(landmark_exit)
    except ValueError as exc:
        raise BackendError(str(exc)) from None


def make_vo_backend(variant: Variant, camera_model: CameraModel, mono: bool, window: int = 40,
                    batch_backend: str = "lm", fixed_definition: str = "blanket",
                    landmark_exit: str = "last-observer"):
    """The VO back end (:class:`fejgraph.backends.protocol.VoBackend`) of an estimator variant.

    - FEJ / STANDARD / FIXED: :class:`fejgraph.backends.vo.SmootherVoBackend` (our smoother
      :class:`fejgraph.engine.Smoother`, KEEP policy, ``window`` poses);
    - BATCH: ``batch_backend="lm"`` (default): :class:`fejgraph.backends.gtsam_vo.LmBatchBackend`,
      GTSAM's Levenberg-Marquardt over the whole history, warm-started every step (a
      ``BatchFixedLagSmoother`` with infinite lag: the same LM code as LOCK-batch, so the two
      differ only by marginalization; converged to LM's tolerance, about 2x cheaper than iSAM2
      here); ``"isam2"``: :class:`fejgraph.backends.gtsam_vo.Isam2BatchBackend`, iSAM2 relinearizing
      every variable at every step (up to 5 updates per frame);
      ``"smoother"``: ``SmootherVoBackend(Variant.BATCH, window=None)``, our LM over all states;
    - LOCK_BATCH / LOCK_INCREMENTAL: GTSAM's ``BatchFixedLagSmoother`` /
      ``IncrementalFixedLagSmoother`` as they are (:mod:`fejgraph.backends.gtsam_vo`).

    ``fixed_definition``: :data:`fejgraph.backends.vo_fixed.FIXED_DEFINITIONS`; ``landmark_exit`` (FEJ and
    STANDARD): :data:`fejgraph.backends.vo_landmark_exit.LANDMARK_EXITS`.

    Raises :class:`BackendError` for an unknown option, or if a GTSAM back end is asked for and unavailable.
    """
    from fejgraph.backends.vo import SmootherVoBackend as ours

    variant = variant if isinstance(variant, Variant) else Variant.parse(str(variant))
    check_vo_options(fixed_definition, landmark_exit)
    if variant is Variant.FIXED and fixed_definition != "blanket":
        from fejgraph.backends.vo_fixed import fixed_backend
        return fixed_backend(fixed_definition, camera_model, mono, window)
    if variant in (Variant.FEJ, Variant.STANDARD) and landmark_exit != "last-observer":
        from fejgraph.backends.vo_landmark_exit import LandmarkExitBackend
        return LandmarkExitBackend(variant, camera_model, mono, window, landmark_exit)
    if variant in (Variant.FEJ, Variant.STANDARD, Variant.FIXED):
        return ours(variant, camera_model, mono, window)
    if variant is Variant.BATCH:
        resolved = resolve_batch_backend(batch_backend)
        if resolved == "lm":
            return _gtsam_vo().LmBatchBackend(camera_model)
        if resolved == "isam2":
            return _gtsam_vo().Isam2BatchBackend(camera_model)
        return ours(Variant.BATCH, camera_model, mono, window=None)
    mod = _gtsam_vo()
    if variant is Variant.LOCK_BATCH:
        return mod.LockBatchBackend(camera_model, window)
    if variant is Variant.LOCK_INCREMENTAL:
        return mod.LockIncrementalBackend(camera_model, window)
    raise BackendError(f"no VO back end for variant {variant.value!r}")  # pragma: no cover


def make_vins_backend(variant, policy, camera, schedule, lm=None, ended_tracks: str | None = None):
    """The VINS back end (:class:`fejgraph.backends.protocol.VinsBackend`) of an estimator variant (a
    :class:`~fejgraph.variants.Variant` or its name).

    - FEJ / STANDARD / FIXED: :class:`fejgraph.backends.vins.SmootherVinsBackend` (our smoother with ``policy``,
      ``lm``: its settings, None for :func:`fejgraph.backends.lm.study_lm_settings`; ``ended_tracks``: DROP's and
      CKLAM's ended tracks, None for :data:`fejgraph.backends.vins.DEFAULT_ENDED_TRACKS`);
    - LOCK_BATCH / LOCK_INCREMENTAL: GTSAM's ``BatchFixedLagSmoother`` / ``IncrementalFixedLagSmoother``
      with ``schedule``'s block stamps (:mod:`fejgraph.backends.gtsam_vins`);
    - BATCH: ``gtsam.ISAM2`` over the whole history (``policy`` and ``schedule`` unused).

    ``camera``: :class:`fejgraph.backends.vins.VinsCamera`; ``schedule``: :class:`fejgraph.backends.vins.WindowSchedule`.
    """
    from fejgraph.backends.vins import DEFAULT_ENDED_TRACKS, SmootherVinsBackend

    v = variant if isinstance(variant, Variant) else Variant.parse(str(variant))
    if v in (Variant.FEJ, Variant.STANDARD, Variant.FIXED):
        return SmootherVinsBackend(v, policy, camera, schedule, lm,
                                   ended_tracks=DEFAULT_ENDED_TRACKS if ended_tracks is None else ended_tracks)
    from fejgraph.backends import gtsam_vins as g

    if v is Variant.LOCK_BATCH:
        return g.LockBatchVinsBackend(camera, schedule)
    if v is Variant.LOCK_INCREMENTAL:
        return g.LockIncrementalVinsBackend(camera, schedule)
    return g.Isam2BatchVinsBackend(camera)
