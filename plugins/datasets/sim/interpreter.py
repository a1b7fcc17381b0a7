"""The realistic scene interpreter's figures: what a detector of the thesis' kind gets wrong, with sources.
(No PyBullet here: the data set's config imports it.)"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class InterpreterNoise(BaseModel):
    """What a real scene interpreter of the thesis' kind gets wrong (Violet fusing LINE-MOD and LINE-MOD&HS template
    matches from a head RGB-D camera, thesis §5.1.2; the thesis gives no detector figures of its own).

    - ``miss_rate``: an unoccluded object is not matched in an update. LINE-MOD's average recognition rate on the
      15 objects of the LINEMOD set is 96.6 % (Hinterstoisser et al., ACCV 2012), so 3.4 % of updates miss.
    - ``min_visible``: an object less than this fraction visible is not matched. Template matching needs most of
      the silhouette: on the occluded LINEMOD scenes (Brachmann et al., ECCV 2014) LINE-MOD's recall falls far
      below its unoccluded rate; half the silhouette is the cut used here.
    - Occlusion by the arm: an object the arm covers has its visual updates suspended, so its existence is
      ``unknown`` until the arm leaves (thesis §5.1.2 and the Fig. 5.7 example); when another object or the hand
      hides it, it is simply not seen (``no``).
    - ``xy_noise``: lateral pose error of a matched template (its pose is that of the nearest of discretely sampled
      templates, then refined): 6 mm. ``depth noise``: axial noise of a Kinect-class sensor,
      sigma_z(z) = 0.0012 + 0.0019 (z - 0.4)^2 m (Nguyen, Izadi & Lovell, 3DIMPVT 2012), ~2 mm at the 0.8-0.9 m
      this camera sees the table from.
    - ``tilt_noise``: degrees of the matched template's orientation (templates every ~10-15 degrees; 5 degrees sd).
    - ``spurious_unknown``: an update whose match is too weak to confirm the object (Violet's fused belief stays
      undecided): 2 % of updates.
    - ``latency`` +- ``latency_jitter``: a symbol describes the scene as it was this long before (LINE-MOD runs at
      about 10 frames/s on a CPU for a few thousand templates, Hinterstoisser et al., ICCV 2011 / TPAMI 2012, plus
      fusion and ROS transport): 0.15 +- 0.05 s.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)
    miss_rate: float = Field(0.034, ge=0, lt=1, description="updates in which an unoccluded object is not matched")
    min_visible: float = Field(0.5, ge=0, le=1, description="visible share of the silhouette below which it is not")
    xy_noise: float = Field(0.006, ge=0, description="lateral pose noise (m); depth noise follows the sensor model")
    tilt_noise: float = Field(5.0, ge=0, description="orientation noise (degrees)")
    spurious_unknown: float = Field(0.02, ge=0, lt=1, description="updates whose weak match leaves the object unknown")
    latency: float = Field(0.15, ge=0, le=2, description="seconds from the scene to its symbol")
    latency_jitter: float = Field(0.05, ge=0, le=1, description="+- seconds around the latency, per update")


def depth_noise(z: float) -> float:
    """Axial noise (m) of a Kinect-class RGB-D camera at distance z (Nguyen, Izadi & Lovell 2012)."""
    return 0.0012 + 0.0019 * (z - 0.4) ** 2
