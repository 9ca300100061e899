"""One exception hierarchy for all of h2h.

Every error a user can cause derives from :class:`H2HError`. Messages say what was wrong
and how to fix it. The CLI turns any ``H2HError`` into one line on stderr and exit code 1.

Add new subclasses here (append; never rename), grouped by pipeline stage.
"""

from __future__ import annotations

from collections.abc import Iterable


class H2HError(Exception):
    """Base class of every error h2h raises on bad input or a failed stage."""


class ConfigError(H2HError):
    """A configuration file or option is malformed or inconsistent."""


class UnknownNameError(H2HError, KeyError):
    """A joint, site, link, group, camera or keypoint name does not exist.

    The message lists the valid names so the user can fix the typo.
    """

    def __init__(self, kind: str, name: str, valid: Iterable[str]):
        valid = list(valid)
        shown = ", ".join(valid[:80]) + (" ..." if len(valid) > 80 else "")
        super().__init__(f"unknown {kind} {name!r}; valid {kind} names are: {shown}")
        self.kind = kind
        self.name = name
        self.valid = valid

    def __str__(self) -> str:  # KeyError would otherwise repr() the message
        return str(self.args[0])


# --- embodiment and kinematics -------------------------------------------------------------
class EmbodimentError(H2HError):
    """A robot model (URDF / MJCF / embodiment.yaml) is invalid or inconsistent."""


class URDFError(EmbodimentError):
    """A URDF file cannot be parsed or uses unsupported features (e.g. floating joints)."""


class KinematicsError(H2HError):
    """Invalid input to forward kinematics or Jacobians (wrong shape, NaN, ...)."""


# --- capture: sessions, calibration, video -------------------------------------------------
class SessionError(H2HError):
    """A session.yaml is missing fields, points at missing files, or is inconsistent."""


class CalibrationError(H2HError):
    """A calibration file is malformed or does not cover the session's cameras."""


class VideoError(H2HError):
    """A video cannot be opened or decoded, or its timing is unusable."""


# --- perception and recovery ---------------------------------------------------------------
class PerceptionError(H2HError):
    """2D keypoint detection or tracking failed for a whole stream."""


class NoPersonFoundError(PerceptionError):
    """No demonstrator was found in a view."""


class KeypointsFormatError(PerceptionError):
    """A 2D keypoints file (own npz or COCO-WholeBody JSON) has the wrong schema, keys or shapes."""


class RecoveryError(H2HError):
    """3D motion recovery cannot proceed (e.g. too few views)."""


class SkeletonFormatError(H2HError):
    """A skeleton.npz has the wrong schema version, keys, shapes or units."""


# --- retargeting ---------------------------------------------------------------------------
class RetargetError(H2HError):
    """Retargeting cannot proceed on this input."""


class LabelsFormatError(H2HError):
    """A labels.npz has the wrong schema version, keys, shapes or joint order."""


class ObjectsFormatError(H2HError):
    """An objects.npz (object meshes, poses and contacts) has the wrong schema, keys or shapes."""


# --- dataset export ------------------------------------------------------------------------
class DatasetError(H2HError):
    """A dataset cannot be written, appended to or read."""


class FeatureMismatchError(DatasetError):
    """An existing dataset's features differ from what is being appended."""


# --- tokenizer and policy ------------------------------------------------------------------
class TokenizerError(H2HError):
    """An action tokenizer cannot be fit, saved, loaded or applied."""


class PolicyError(H2HError):
    """A policy cannot be built, trained, loaded or served."""


# --- importers and batch -------------------------------------------------------------------
class ImportFormatError(H2HError):
    """A motion file given to ``h2h import`` (EgoDex, SMPL-X/H, MANO, DexYCB, Ego-Exo4D) is missing,
    malformed or not in the format named."""


class BatchError(H2HError):
    """``h2h batch`` cannot start: bad SOURCES, manifest rows, or an unusable output folder."""


# --- main job ------------------------------------------------------------------------------
class StageError(H2HError):
    """A stage of ``h2h convert`` failed; names the stage and wraps the cause."""

    def __init__(self, stage: str, cause: BaseException):
        super().__init__(f"stage '{stage}' failed: {cause}")
        self.stage = stage
        self.cause = cause
