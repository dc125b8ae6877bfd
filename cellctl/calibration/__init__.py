"""Calibrating the hand's stereo pair from images of a ChArUco board.

The commands of ``shared/spec/calibration-contract.md`` (``cellctl calibrate
stereo`` and ``cellctl calibrate hand-eye``) are built from, by job:

- :mod:`~cellctl.calibration.board`: ``board.yaml`` and OpenCV's board;
- :mod:`~cellctl.calibration.detection`: corners in one image, sub-pixel;
- :mod:`~cellctl.calibration.files`: the pairs file, the flange-to-hand file,
  writing OUT.yaml atomically;
- :mod:`~cellctl.calibration.views`: the pairs used, the dropped ones and why,
  the outlier rule;
- :mod:`~cellctl.calibration.estimation`: initial guesses with OpenCV's
  separate functions;
- :mod:`~cellctl.calibration.refinement`: the joint least-squares refinements;
- :mod:`~cellctl.calibration.stereo`, :mod:`~cellctl.calibration.hand_eye`:
  the two calibrations end to end;
- :mod:`~cellctl.calibration.report`: coverage, tilt variety, warnings, the
  coverage picture;
- :mod:`~cellctl.calibration.geometry`: transforms and OpenCV's camera model.

Errors are those of :mod:`cellctl.errors`: ConfigError for the board and
cameras files, InputError for pairs, images and too few usable pairs (both
exit code 2 at the CLI).  Frames and units are those of the vision contract
(mm, degrees in reports, OpenCV camera axes).
"""
