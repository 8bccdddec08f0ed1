"""The ``specular_only`` BSDF plugin: the Blinn-Phong highlight alone.

Parameters: the ``pluginparameters`` table of the class docstring.
"""
from __future__ import annotations

import mitsuba as mi

from npr_mi.shading.bsdf import npr_bsdf_base


class SpecularOnlyBSDF(npr_bsdf_base()):
    r"""
    .. _bsdf-specular_only:

    Specular highlight only (:monosp:`specular_only`)
    -------------------------------------------------

    .. pluginparameters::

     * - specular
       - |float|
       - Specular coefficient :math:`k_s`. (Default: 1.0)

     * - shininess
       - |float|
       - Blinn-Phong exponent :math:`\alpha \ge 0`. (Default: 32)

     * - roughness
       - |float| or |texture|
       - Optional roughness :math:`r \in [0, 1]`; scales the term by :math:`1 - r`.
         (Default: none, no scaling)

     * - albedo
       - |spectrum| or |texture|
       - Accepted for symmetry with the other styles and reported as the
         diffuse reflectance; it does not enter the value. (Default: 0.5)

    The Blinn-Phong specular term alone, :math:`k_s \max(N \cdot H, 0)^\alpha`
    (``npr_mi.shading.formulas.specular_only``), white.

    .. tabs::

        .. code-tab:: xml

            <bsdf type="specular_only">
                <float name="shininess" value="100"/>
            </bsdf>

        .. code-tab:: python

            'type': 'specular_only',
            'shininess': 100.0
    """

    style = "specular"
    plugin_name = "specular_only"


mi.register_bsdf("specular_only", lambda props: SpecularOnlyBSDF(props))
