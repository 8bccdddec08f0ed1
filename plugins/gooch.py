"""The ``gooch`` BSDF plugin: Gooch cool-to-warm shading.

Parameters: the ``pluginparameters`` table of the class docstring.
"""
from __future__ import annotations

import mitsuba as mi

from npr_mi.shading.bsdf import npr_bsdf_base, params_from_props
from npr_mi.shading.formulas import GOOCH_PRESETS, GoochParams


class GoochBSDF(npr_bsdf_base()):
    r"""
    .. _bsdf-gooch:

    Gooch cool-to-warm shading (:monosp:`gooch`)
    --------------------------------------------

    .. pluginparameters::

     * - albedo
       - |spectrum| or |texture|
       - Diffuse colour :math:`k_d` (linear RGB). (Default: 0.5)

     * - preset
       - |string|
       - Starting values of :math:`b, y, \alpha, \beta`: ``gooch1998``
         (0.4, 0.4, 0.2, 0.6, Gooch et al. 1998) or ``paper`` (0.5, 0.25, 0.25,
         0.55); the parameters below override it. (Default: ``gooch1998``)

     * - b
       - |float|
       - Blue of the cool colour :math:`k_{cool} = (0, 0, b) + \alpha k_d`.

     * - y
       - |float|
       - Yellow of the warm colour :math:`k_{warm} = (y, y, 0) + \beta k_d`.

     * - alpha
       - |float|
       - Share :math:`\alpha` of the albedo in the cool colour.

     * - beta
       - |float|
       - Share :math:`\beta` of the albedo in the warm colour.

     * - specular
       - |float|
       - :math:`k_s` of an optional white Blinn-Phong highlight. (Default: 0, none)

     * - shininess
       - |float|
       - Exponent of that highlight. (Default: 32)

     * - roughness
       - |float| or |texture|
       - Optional roughness; scales the highlight by :math:`1 - r`. (Default: none)

    Evaluates :math:`t\, k_{warm} + (1 - t)\, k_{cool}` with :math:`t = (1 + L \cdot N)/2`:
    warm on the side facing the light, cool on the side facing away
    (``npr_mi.shading.formulas.gooch``).

    .. tabs::

        .. code-tab:: xml

            <bsdf type="gooch">
                <rgb name="albedo" value="0.7, 0.7, 0.7"/>
                <string name="preset" value="paper"/>
            </bsdf>

        .. code-tab:: python

            'type': 'gooch',
            'albedo': {'type': 'rgb', 'value': 0.7},
            'preset': 'paper'
    """

    style = "gooch"
    plugin_name = "gooch"

    def read_params(self, props, params_cls):
        name = props.get("preset", "gooch1998")
        if name not in GOOCH_PRESETS:
            raise ValueError(f"gooch: preset: unknown Gooch preset {name!r} "
                             f"(expected one of {', '.join(GOOCH_PRESETS)})")
        return params_from_props(GoochParams, props, self.plugin_name, base=GOOCH_PRESETS[name])


mi.register_bsdf("gooch", lambda props: GoochBSDF(props))
