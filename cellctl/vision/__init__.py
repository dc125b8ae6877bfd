"""The photo-model recognizer of the cloth paper (``shared/seeds/000_…``, §3).

- :mod:`camera`      pinhole + OpenCV distortion, projection of many poses at once
- :mod:`poses`       φ = (x, y, z, θ) or (x, y, z, quaternion) → T_H_M
- :mod:`photomodel`  S_in / S_out dots from the entry camera's photos (§3.2)
- :mod:`model_file`  the photo model and its .npz file format
- :mod:`segmentation` belt and item regions of the entry camera's photos
- :mod:`hue`         hue as an angle (circular difference and mean)
- :mod:`glints`      the bag's specular glints (flattened, masked)
- :mod:`rectify`     hand images undistorted at half size (pinhole projection after it)
- :mod:`fitness`     Eqs. 5–7 (hue votes) and the smooth refinement score
- :mod:`kernels`     the scores' per-dot loops, compiled (numba)
- :mod:`search.ga`   the paper's GA (12-bit genes, selection 0.4, mutation 0.3)
- :mod:`refine`      local search after the GA (scale and z fixed by both cameras)
- :mod:`recognizer`  :class:`Recognizer` — one pair of images → :class:`Recognition`

Frames and file formats follow ``shared/spec/vision-contract.md``.
"""
