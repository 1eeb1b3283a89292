"""The card fit's data types: :class:`CardData` (the card's pixels), :class:`Indirect` (the light
they receive besides the sun) and :class:`NotIdentifiable`. Below the card selection and the
indirect-light gather, which both use them."""

from __future__ import annotations

import equinox as eqx
from jaxtyping import Array, Float

from ..errors import NumericalError
from ..irradiance import Surface

__all__ = ["Indirect", "CardData", "NotIdentifiable"]


class Indirect(eqx.Module):
    """Light reaching the card's pixels other than the direct sun, from :func:`~relightjax.calibrate.indirect_light`.

    The irradiance of card pixel ``p`` is ``I_a * sky_p + bounce_p + E * (max(0, n.s) V + hidden_p(s))``
    (per channel, ``(3, M)`` arrays): ``sky`` the cosine-weighted fraction of the hemisphere that
    sees the sky (the uniform sky of irradiance ``I_a`` on an unoccluded surface: the
    SCENE_FORMAT ``ambient``), ``bounce`` the irradiance from the scene's radiance as the photo
    shows it. Scene points the rays hit that the camera does not see are predicted: other parts
    by the mean radiance the card's rays see of that part; the card's own hidden points (the back
    of a fin, the base behind it) by the card model itself, whose terms - the ambient and bounce
    parts folded into ``sky`` and ``bounce``, the sun part from the points ``hid_*`` (weight
    ``hid_w``, pixel ``hid_pix``) - depend on the lighting.

    ``mode``: ``'scene'`` (rays against the mesh), ``'ground'`` (view factors ``(1 +- n.u)/2``
    of the sky and of a ground of the mean observed radiance around the card, no self-bounce) or
    ``'sky'`` (the sky's occlusion by the mesh alone, no bounce: a photo of direct light only).
    """

    sky: Float[Array, "3 M"]
    bounce: Float[Array, "3 M"]
    hid_position: Float[Array, "3 Q"]
    hid_normal: Float[Array, "3 Q"]
    hid_tri: Array
    hid_pix: Array
    hid_w: Float[Array, "3 Q"]
    mode: str = eqx.field(static=True, default="scene")
    rays: int = eqx.field(static=True, default=0)

    @property
    def num_hidden(self) -> int:
        return int(self.hid_pix.shape[0])


class CardData(eqx.Module):
    """Card pixels: ``L (3, M)`` observed linear values, ``surf`` their surface samples,
    ``weight (M,)`` (0 for dropped pixels), ``albedo (3,)``, ``pixels (M, 2)`` int (row, col),
    ``footprint`` the median size of a card pixel on the card, internal units (0 if unknown),
    ``indirect`` the observed indirect light (:class:`Indirect`) or ``None`` (the paper's model)."""

    L: Float[Array, "3 M"]
    surf: Surface
    weight: Float[Array, " M"]
    albedo: Float[Array, "3"]
    pixels: Array
    footprint: float = eqx.field(static=True, default=0.0)
    indirect: Indirect | None = None

    @property
    def size(self) -> int:
        return int(self.L.shape[1])


class NotIdentifiable(NumericalError):
    """The data do not determine the sun (e.g. the card is entirely in shade)."""

