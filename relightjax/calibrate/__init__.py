"""Light estimation from the calibration card (paper section 5), crude and fitted.

The card (``calibration.parts`` of the mesh and/or ``calibration.mask``) is a white object of
known albedo ``rho`` with several orientations. Each of its pixels obeys the paper's model

    L = gain * rho / pi * (I_a + E * max(0, n.s) * V(s))

in the sun direction ``s``, ambient ``I_a`` and sun irradiance ``E`` (RGB). A white card in a
real scene also receives light bounced off the ground and off its own faces, which that model
takes for sky (a vertical face sees only half the sky, but the ground and the card's base
instead). :func:`card_pixels` therefore gathers, by default, each card pixel's view of the sky
and the radiance the photo shows of everything else it sees (:func:`indirect_light`, Embree rays
against the mesh), and the fit uses

    L = gain * rho / pi * (I_a * sky + bounce + E * (max(0, n.s) * V(s) + hidden(s)))

with no new unknown: ``I_a`` is then the sky's irradiance on an unoccluded surface (the
SCENE_FORMAT ``ambient``), ``bounce`` is observed, ``hidden`` the sun's share of the light from
card points the camera does not see (the back of the fin).

- :func:`crude_estimate` is the paper's manual procedure: the sun direction from the shadow of
  an object of known height (its base and shadow-tip pixels), or - when no points are given - the
  best direction on a grid of the hemisphere; ambient from card pixels in shade; sun from card
  pixels in sun against shade, with the cosine fall-off.
- :func:`fit_lighting` is a robust optimistix Levenberg-Marquardt fit of that model over the
  sun direction (a tangent-plane chart around the current estimate: no arccos, no pole), log
  ambient and log sun RGB (so both stay positive and the problem is scaled), and optionally a log
  gain. Hard visibility has zero gradient, so the fit uses a *soft* visibility
  (:func:`soft_occlusion`) whose width shrinks over the rounds; outlier pixels are down-weighted
  by iteratively reweighted least squares (Cauchy weights); several starts (the crude estimate
  and the best distinct grid directions) guard against wrong basins. It returns the lighting,
  its covariance from ``J^T W J``, residual statistics and the solver's result, and raises
  :class:`~relightjax.errors.NumericalError` for a failed solve or an unidentifiable sun
  (card entirely in shade) instead of returning it silently.

A facade over small modules: ``_types`` (:class:`CardData`, :class:`Indirect`,
:class:`NotIdentifiable`), ``_card`` (:func:`card_pixels`), ``_indirect`` (:func:`indirect_light`,
:func:`hidden_sun`), ``_model`` (:func:`card_model`, :func:`soft_occlusion`), ``_crude``
(:func:`crude_estimate` and the direction searches), ``_fit`` (:func:`fit_lighting`,
:class:`LightFit`).
"""

from ..sampling import hemisphere_grid
from ._card import card_pixels
from ._crude import CrudeResult, crude_estimate
from ._fit import LightFit, fit_lighting
from ._indirect import hidden_sun, hidden_sun_at, indirect_light, linearised_hidden
from ._model import card_model, soft_occlusion
from ._types import CardData, Indirect, NotIdentifiable

__all__ = ["CardData", "Indirect", "NotIdentifiable", "card_pixels", "indirect_light", "hidden_sun", "hidden_sun_at",
           "linearised_hidden", "card_model", "soft_occlusion", "CrudeResult", "crude_estimate", "LightFit", "fit_lighting", "hemisphere_grid"]
