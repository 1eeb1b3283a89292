"""Light estimation (docs/method.md's modules): a facade that only re-exports.

- the card fit (:mod:`relightjax.calibrate`: card data, crude, optimistix fit) and its robust
  wrapper :func:`fit_card` (faces no lighting explains excluded, honest uncertainty);
- :mod:`.cardless`: the sun/sky ratio from pixel pairs across shadow edges and the whole cardless
  fit, with :mod:`.sun_search`: the sun from the scene's own cast shadows (Madsen & Nielsen 2008);
- :mod:`.sunpos`: the sun from time and place (pvlib's NREL SPA) and EXIF;
- :mod:`.diagnostics`: uncertainty, identifiability, outlier faces.
"""

from ..calibrate import (CardData, Indirect, LightFit, NotIdentifiable, card_pixels, crude_estimate,
                         fit_lighting)
from .card import CardFit, fit_card
from .cardless import SceneFit, fit_scene_lighting, usable_pixels
from .diagnostics import identifiability, outlier_faces, sandwich_covariance
from .sunpos import Capture, exif_capture, solar_position, sun_direction, sun_direction_of

__all__ = ["CardData", "Indirect", "LightFit", "NotIdentifiable", "card_pixels", "crude_estimate", "fit_lighting",
           "CardFit", "fit_card", "SceneFit", "fit_scene_lighting", "usable_pixels", "identifiability",
           "outlier_faces", "sandwich_covariance", "Capture", "exif_capture", "solar_position", "sun_direction",
           "sun_direction_of"]
