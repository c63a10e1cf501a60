"""OpenCV's calibrations that the experiments put beside the toolkit's."""

import numpy as np


def rotating_camera(rec, gap: int = 10) -> dict:
    """``cv2.detail.calibrateRotatingCamera`` (no lens model) on RANSAC homographies of
    ``rec``'s tracks between frames ``gap`` apart, in coordinates centred on the image:
    it returns K with the principal point where the origin is (tried on exact pinhole
    homographies, it recovers f to 1e-4 and puts the principal point at the origin).
    ``ok`` False when OpenCV gives no K."""
    import cv2

    px, mask = np.asarray(rec.pixels), np.asarray(rec.mask)
    w, h = rec.image_size
    centre = np.array([[1.0, 0, -w / 2], [0, 1.0, -h / 2], [0, 0, 1.0]])
    hs = []
    for a in range(0, rec.n_frames - gap, 2):
        both = mask[a] & mask[a + gap]
        if both.sum() < 12:
            continue
        hm, _ = cv2.findHomography(px[a, both], px[a + gap, both], cv2.RANSAC, 1.0)
        if hm is not None:
            hc = centre @ hm @ np.linalg.inv(centre)
            hs.append(hc / hc[2, 2])
    ok, k = cv2.detail.calibrateRotatingCamera(hs)
    k = np.asarray(k)
    if not ok or k.shape != (3, 3):
        return {"ok": False, "n_homographies": len(hs)}
    k = np.linalg.inv(centre) @ k / k[2, 2]
    return {"ok": True, "n_homographies": len(hs), "fx": k[0, 0], "fy": k[1, 1], "u0": k[0, 2], "v0": k[1, 2]}
