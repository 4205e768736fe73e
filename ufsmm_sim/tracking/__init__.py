"""Vision micro-force sensing: frames in, :class:`ForceReading` out. Never sees ground truth.

The colour tracker (the product), by job:

- :mod:`.color`: :class:`~.color.ColorTracker`, which composes the parts below per frame;
- :mod:`.layout`: the robot's shapes in robot-frame pixels (from :mod:`ufsmm_sim.geometry`);
- :mod:`.track`: pose prediction between frames, the search window, the image velocity;
- :mod:`.segment` and :mod:`.colours`: HSV classes, segmentation, start-up tuning;
- :mod:`.unmix`: each pixel's fiducial fraction by colour unmixing (blur-invariant);
- :mod:`.blobs`: finding and measuring the fiducials (mass, centroid, moments);
- :mod:`.heading`: the heading from the robot's outer edges (search and robust fit);
- :mod:`.gates`: the plausibility gates (when a frame must say ``ok=False``);
- :mod:`.reading`: :class:`~.reading.ForceReading` and its CSV row.

Beside it: :mod:`.feature` (the paper's SIFT/SURF baseline), :mod:`.paper` (the paper's
colour pipeline as described, for comparison), :mod:`.parts` (part detector),
:mod:`.overlay` and :mod:`.sources` (drawing, frame sources).
"""
