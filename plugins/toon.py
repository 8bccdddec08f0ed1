"""The ``toon`` BSDF plugin: toon (cel) shading.

Parameters: the ``pluginparameters`` table of the class docstring.
"""
from __future__ import annotations

import mitsuba as mi

from npr_mi.shading.bsdf import npr_bsdf_base, params_from_props
from npr_mi.shading.formulas import ToonParams


class ToonBSDF(npr_bsdf_base()):
    r"""
    .. _bsdf-toon:

    Toon (cel) shading (:monosp:`toon`)
    -----------------------------------

    .. pluginparameters::

     * - albedo
       - |spectrum| or |texture|
       - Base colour :math:`k_d` (linear RGB). (Default: 0.5)

     * - thresholds
       - |string|
       - Strictly increasing band boundaries :math:`t_1 < \dots < t_{N-1}` on
         :math:`L \cdot N`, e.g. ``"0.0, 0.5"``; a value exactly at a threshold
         belongs to the brighter band. (Default: ``"0.4"``)

     * - levels
       - |string|
       - The :math:`N` band intensities, darkest first; band :math:`k` shows
         :math:`\mathrm{level}_k k_d`. (Default: ``"<ambient>, 1"``)

     * - ambient
       - |float|
       - Shorthand for two bands: ``levels = (ambient, 1)``; only without
         ``levels``. (Default: 0.1)

     * - rim
       - |float|
       - Strength of a white rim light :math:`\mathrm{rim}\,(1 - N \cdot V)^p`. (Default: 0, none)

     * - rim_power
       - |float|
       - Rim exponent :math:`p`. (Default: 4)

     * - specular
       - |float|
       - Strength of a white hard-edged specular spot. (Default: 0, none)

     * - shininess
       - |float|
       - Exponent :math:`\alpha` of the spot's lobe :math:`\max(N \cdot H, 0)^\alpha`. (Default: 64)

     * - spot_threshold
       - |float|
       - The spot covers :math:`(1 - r) \max(N \cdot H, 0)^\alpha \ge` this value, in [0, 1]. (Default: 0.5)

     * - roughness
       - |float| or |texture|
       - Optional roughness :math:`r`; shrinks the spot. (Default: none)

    Hard bands on :math:`L \cdot N` (``npr_mi.shading.formulas.toon``); the
    default is two bands split at 0.4: lit = albedo, shadow = 0.1 · albedo.

    .. tabs::

        .. code-tab:: xml

            <bsdf type="toon">
                <rgb name="albedo" value="0.9, 0.4, 0.1"/>
                <string name="thresholds" value="0.0, 0.5"/>
                <string name="levels" value="0.1, 0.5, 1.0"/>
                <float name="rim" value="0.5"/>
            </bsdf>

        .. code-tab:: python

            'type': 'toon',
            'thresholds': '0.0, 0.5',
            'levels': '0.1, 0.5, 1.0'
    """

    style = "toon"
    plugin_name = "toon"

    def read_params(self, props, params_cls):
        base = ToonParams()
        if "ambient" in props:
            if "levels" in props:
                raise ValueError("toon: ambient: give either ambient or levels, not both")
            amb = props["ambient"]
            if not amb >= 0:
                raise ValueError(f"toon: ambient: must be >= 0, got {amb}")
            n = len(ToonParams().thresholds)
            base = ToonParams(levels=(float(amb),) + (1.0,) * n)
        return params_from_props(ToonParams, props, self.plugin_name, base=base)


mi.register_bsdf("toon", lambda props: ToonBSDF(props))
