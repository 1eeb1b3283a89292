"""Options of the transport mode and the counts chosen from a scene's size."""

from __future__ import annotations

import dataclasses
import math


from ..errors import SceneError


MODES = ("auto", "on", "off")
# auto: the indirect share of the photo's light below which the mode stays off, and the least
# bounce_slope (1: the photo shows the bounce light the transport predicts, 0: it shows none)
AUTO_MIN_SHARE = 0.03
AUTO_MIN_SLOPE = 0.3


@dataclasses.dataclass(frozen=True)
class TransportOptions:
    """Settings of the indirect-light precompute.

    ``patches``: patch count (0: :func:`patch_count` from the scene); ``patch_samples``: direct
    sub-samples per patch; ``patch_rays``: form-factor rays per patch; ``gather_stride``: pixel
    stride of the final-gather grid (0: from the image size, about 20-40k points);
    ``gather_rays``: rays per gather point; ``max_reflectance``: the clamp of estimated
    reflectances (< 1, so the transfer converges); ``prior_reflectance``: hidden surfaces of a
    part nobody sees; ``part_reflectance``: ``{part_index: (r, g, b)}`` given reflectances
    (from scene.yaml's ``reflectance`` key); ``iterations``: fixed-point rounds of the
    reflectance estimate; ``screen_share``: the share of patches placed by the pixels that see
    a surface instead of by its area; ``gather_filter``: the 3x3 filter of the gathered values
    over grid neighbours on the same surface; ``sample_gather``: the final gather reads each
    patch sub-sample's own direct light for the last bounce (``False``: the patch's mean, which
    smears shadows smaller than a patch); ``seed``: the Monte Carlo seed."""

    patches: int = 0
    patch_samples: int = 8
    patch_rays: int = 256
    gather_stride: int = 0
    gather_rays: int = 64
    max_reflectance: float = 0.95
    prior_reflectance: float = 0.5
    part_reflectance: tuple = ()
    iterations: int = 6
    screen_share: float = 0.5
    gather_filter: bool = True
    sample_gather: bool = True
    seed: int = 0

    def check(self) -> "TransportOptions":
        if not 0.0 < self.max_reflectance < 1.0:
            raise SceneError(f"expected 0 < max_reflectance < 1 (a reflectance of 1 or more never converges), "
                             f"got {self.max_reflectance!r}", key="interreflection.max_reflectance")
        for k in ("patch_samples", "patch_rays", "gather_rays", "iterations"):
            if int(getattr(self, k)) < 1:
                raise SceneError(f"expected a positive integer, got {getattr(self, k)!r}", key=f"interreflection.{k}")
        if not 0.0 <= self.screen_share < 1.0:
            raise SceneError(f"expected 0 <= screen_share < 1, got {self.screen_share!r}", key="interreflection.screen_share")
        for k in ("patches", "gather_stride"):
            if int(getattr(self, k)) < 0:
                raise SceneError(f"expected 0 (automatic) or a positive integer, got {getattr(self, k)!r}",
                                 key=f"interreflection.{k}")
        return self


def patch_count(area_internal: float, pixels: int) -> int:
    """Default patch count: 2,048 (measured against 1k/4k in docs/accuracy.md), fewer for tiny
    images. The dense operator is 3 M^2 floats (48 MiB at 2,048)."""
    return int(min(2048, max(256, pixels // 64)))


def gather_stride_for(pixels: int) -> int:
    """Grid stride giving about 20-40k final-gather points."""
    return int(max(2, round(math.sqrt(pixels / 25_000))))


PROBE = TransportOptions(patches=256, patch_samples=4, patch_rays=64, gather_rays=16)
