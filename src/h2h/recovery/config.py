"""Options of the motion recovery (:class:`RecoveryConfig`)."""

from __future__ import annotations

from dataclasses import dataclass, field

from h2h.artifacts import KEYPOINT_NAMES
from h2h.errors import ConfigError, UnknownNameError
from h2h.recovery import temporal
from h2h.recovery.model_fit import FitConfig
from h2h.recovery.triangulation import DEFAULT_THRESHOLD_PX

#: What a capture shows: the upper body with hands, or the hands alone (close range).
SUBJECTS: tuple[str, ...] = ("body", "hands")

#: Keypoints the rotation refinement fits by default: the body model's arm keypoints (its own
#: wrists, not the hand model's) and the hand model's rigid palm (wrist, index/middle/pinky MCP).
#: Each detector's points are triangulated on their own: the two models' wrists disagree by up to
#: ~16 px in a view, and one track mixing them made the refined rotations fit that disagreement
#: (pose2sim-single, LOO elbows 13.0 px with the mixed wrists, 12.5 px with these keypoints).
DEFAULT_REFINE_KEYPOINTS: tuple[str, ...] = tuple(
    [f"{s}_{j}" for s in ("left", "right") for j in ("shoulder", "elbow", "wrist")]
    + [f"{s}_hand_{j}" for s in ("left", "right") for j in ("wrist", "index_mcp", "middle_mcp", "pinky_mcp")]
)


@dataclass(frozen=True)
class RecoveryConfig:
    """Options of the recovery (frozen, picklable).

    Attributes:
        threshold_px: drop the worst view while its reprojection error exceeds this [px].
        huber_px: optional Huber IRLS re-weighting of the views left after dropping [px]
            (:func:`h2h.recovery.triangulation.triangulate_normalized`); None = off.
        min_confidence: detections below this confidence are ignored.
        max_gap: longest gap filled by interpolation [frames].
        cutoff_body_hz: low-pass cutoff of body keypoints [Hz].
        cutoff_hand_hz: low-pass cutoff of hand keypoints [Hz].
        filter_order: Butterworth order (applied forwards and backwards).
        bone_alpha: strength of the bone-length correction in [0, 1].
        monocular: place single-view keypoints from world landmarks.
        fix_left_right: undo per-view left/right label swaps of the detector (views from behind),
            see :mod:`h2h.recovery.laterality`.
        wrist_from_hand: in a view where the hand model found a hand, its wrist landmark (from
            the high-resolution hand crop) replaces the body model's wrist as the 2D
            observation of ``{side}_wrist`` (on pose2sim-single it is ~4 px more consistent
            across views); the body wrist is kept where no hand was found.
        estimate_offsets: estimate per-camera time offsets from the keypoints and add them to the
            given ones (:mod:`h2h.recovery.sync`; needs >= 3 views; off by default because a
            biased calibration can be absorbed by a wrong offset; with ``refine_extrinsics``
            the offsets are estimated with the refined rotations).
        refine_extrinsics: with >= 3 views, refine each camera's rotation from the body model's
            arm keypoints and the hand model's palm keypoints before triangulating
            (:mod:`h2h.recovery.refine`). The leave-one-view-out numbers are then cross-fitted:
            refined on one half of the clip, measured on the other.
        refine_sigma_deg: prior sigma of the rotation refinement [deg].
        refine_keypoints: names of the keypoints the refinement fits, observed before the
            ``wrist_from_hand`` substitution (default :data:`DEFAULT_REFINE_KEYPOINTS`).
        spike_threshold_m: before gap filling and low-pass, drop body-keypoint samples that
            deviate from their neighbours' prediction by more than this [m] (and 4 robust sigmas),
            :func:`h2h.recovery.temporal.reject_spikes`; the gaps are then filled as usual.
            None = off. On pose2sim-single it lowers the LOO elbow / wrist error by ~3 px: the
            low-pass otherwise spreads single bad triangulations over their neighbours.
        smooth: run the temporal stage (spike rejection + gap filling + low-pass + bones);
            False = raw triangulation.
        subject: ``"body"`` (upper body + hands) or ``"hands"`` (close-range hands-only captures:
            no body keypoints are recovered; perception runs MediaPipe Hands on whole frames).
        model_fit: fit the subject-calibrated articulated model to all views over the whole clip
            (:mod:`h2h.recovery.model_stage`), initialised from the per-keypoint reconstruction;
            False = the per-keypoint reconstruction (needs ``smooth``; raw triangulation never fits).
        fit: options of the model fit (:class:`h2h.recovery.model_fit.FitConfig`).
        max_view_residual_px: the fit fails (RecoveryError) when a view's median reprojection error
            exceeds this [px]: the model cannot explain the views (e.g. a wrong calibration).
        redetect_hands: in :func:`h2h.recovery.pipeline.recover_session` (body captures with the
            model fit), look again for each hand no view detected on a frame: the hand landmark
            model on the box the fitted 3D hand predicts in each view; accepted detections enter a
            second fit (:mod:`h2h.recovery.redetect`).
        redetect_max_palm_error: the re-detection's gate: the median distance of a detected
            palm's points (wrist and four MCPs) from the model's projection, at most this many palm
            lengths (the palm's length at its depth in that view).
        redetect_refit_window_s: the fit after the re-detection solves again only the frames within
            this many seconds of a frame with a new detection, the rest of the first fit held
            (:func:`h2h.recovery.model_fit.refit_frames`); None: the whole clip again, warm-started.
            On SYNTHETIC captures (a right hand unseen on 3 frames, 30 and 60 fps) the whole-clip
            refit moves frames farther than ~0.15 s from the new detections by <= 0.15 mm (its bone
            length update), and a 0.1 or 0.25 s window gives the same hand error on the gap.
        redetect_crop_budget_mb: the first pass keeps, per view, up to this many MiB of the image
            around each pose wrist whose hand it missed (:class:`h2h.perception.hand_landmarks.HandCrops`),
            so the re-detection runs on those crops (the same landmarks) instead of decoding the frames
            again (pose2sim-single: 14-40 MiB per view for its 100 frames, 27 of its 28 requests
            served; decoding costs ~7 ms CPU per 1080x1920 frame, from the keyframe on). Frames past
            the budget are decoded again; 0: keep none.
        output_fps: output rate [Hz] (None: the session's, else the ego / first exo rate). Where
            the views' own rate is an integer multiple of it (30 of 60 fps),
            :func:`h2h.recovery.pipeline.recover_session` still fits every detected frame (at the
            views' rate) and outputs the frames at the output instants.
        tolerance_s: frame-time tolerance of the alignment [s] (None: half an output period).
    """

    threshold_px: float = DEFAULT_THRESHOLD_PX
    huber_px: float | None = None
    min_confidence: float = 0.3
    max_gap: int = temporal.DEFAULT_MAX_GAP
    cutoff_body_hz: float = temporal.DEFAULT_CUTOFF_HZ["body"]
    cutoff_hand_hz: float = temporal.DEFAULT_CUTOFF_HZ["hand"]
    filter_order: int = 2
    bone_alpha: float = 0.5
    monocular: bool = True
    fix_left_right: bool = True
    wrist_from_hand: bool = True
    estimate_offsets: bool = False
    refine_extrinsics: bool = True
    refine_sigma_deg: float = 1.0
    refine_keypoints: tuple[str, ...] = DEFAULT_REFINE_KEYPOINTS
    spike_threshold_m: float | None = 0.05
    smooth: bool = True
    subject: str = "body"
    model_fit: bool = True
    fit: FitConfig = field(default_factory=FitConfig)
    max_view_residual_px: float = 25.0
    redetect_hands: bool = True
    redetect_max_palm_error: float = 0.5
    redetect_refit_window_s: float | None = 0.2
    redetect_crop_budget_mb: float = 128.0
    output_fps: float | None = None
    tolerance_s: float | None = None

    def __post_init__(self) -> None:
        if self.subject not in SUBJECTS:
            raise UnknownNameError("recovery subject", self.subject, SUBJECTS)
        for name in self.refine_keypoints:
            if name not in KEYPOINT_NAMES:
                raise UnknownNameError("keypoint", name, KEYPOINT_NAMES)
        if self.redetect_crop_budget_mb < 0:
            raise ConfigError(
                "redetect_crop_budget_mb must be >= 0 (0: decode the frames again), "
                f"got {self.redetect_crop_budget_mb}")
