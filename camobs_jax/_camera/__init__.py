"""The camera: the paper's pinhole (eqs 5-7) as flat intrinsics, and the camera
models with lens distortion (:mod:`._models`)."""

from ._intrinsics import (
    INTRINSIC_NAMES,
    THETA_NAMES,
    back_project,
    intrinsic_matrix,
    intrinsics_from_theta,
    project,
    project_components,
    theta_from_intrinsics,
)
from ._models import (
    DISTORTION_MODELS,
    CameraModel,
    KannalaBrandt,
    Pinhole,
    RadialTangential,
    camera_model,
)

__all__ = [
    "INTRINSIC_NAMES", "THETA_NAMES", "back_project", "intrinsic_matrix", "intrinsics_from_theta", "project",
    "project_components", "theta_from_intrinsics", "DISTORTION_MODELS", "CameraModel", "KannalaBrandt", "Pinhole",
    "RadialTangential", "camera_model",
]
