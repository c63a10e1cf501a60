"""OpenCV and scikit-image are optional dependencies of the video code (the ``video``
extra): imported on first use, with the install hint in the error when missing."""

INSTALL_HINT = "pip install camobs-jax[video]"


def _cv2():
    try:
        import cv2
    except ImportError as err:
        raise ImportError(f"video reading, synthesis and tracking need OpenCV: {INSTALL_HINT}") from err
    return cv2
