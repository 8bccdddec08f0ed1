"""The ``blinn_phong`` BSDF plugin: Blinn-Phong shading.

Parameters: the ``pluginparameters`` table of the class docstring.
"""
from __future__ import annotations

import mitsuba as mi

from npr_mi.shading.bsdf import npr_bsdf_base


class BlinnPhongBSDF(npr_bsdf_base()):
    r"""
    .. _bsdf-blinn_phong:

    Blinn-Phong shading (:monosp:`blinn_phong`)
    -------------------------------------------

    .. pluginparameters::

     * - albedo
       - |spectrum| or |texture|
       - Diffuse colour :math:`k_d` (linear RGB). (Default: 0.5)

     * - ambient
       - |float|
       - Ambient coefficient :math:`k_a`; the ambient colour is :math:`k_a k_d`. (Default: 0.1)

     * - specular
       - |float|
       - Specular coefficient :math:`k_s` of the white highlight. (Default: 0.5)

     * - shininess
       - |float|
       - Blinn-Phong exponent :math:`\alpha \ge 0`. (Default: 32)

     * - roughness
       - |float| or |texture|
       - Optional roughness :math:`r \in [0, 1]`; scales the specular term by
         :math:`1 - r`. (Default: none, no scaling)

    Evaluates :math:`k_a k_d + k_d \max(L \cdot N, 0) + k_s \max(N \cdot H, 0)^\alpha`
    with :math:`H = (L + V) / |L + V|` (``npr_mi.shading.formulas.blinn_phong``).
    The ``npr`` integrator returns that value per pixel for its light; Mitsuba's
    physical integrators use it as the reflectance of a cosine lobe.

    .. tabs::

        .. code-tab:: xml

            <bsdf type="blinn_phong">
                <rgb name="albedo" value="0.8, 0.3, 0.2"/>
                <float name="shininess" value="64"/>
            </bsdf>

        .. code-tab:: python

            'type': 'blinn_phong',
            'albedo': {'type': 'rgb', 'value': [0.8, 0.3, 0.2]},
            'shininess': 64.0
    """

    style = "blinn_phong"
    plugin_name = "blinn_phong"


mi.register_bsdf("blinn_phong", lambda props: BlinnPhongBSDF(props))
