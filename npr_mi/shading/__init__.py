"""NPR shading: the formulas (once, on Dr.Jit arrays), the light model and the field path.

* :mod:`npr_mi.shading.formulas` — ``blinn_phong``, ``specular_only``,
  ``gooch``, ``toon`` and their parameter dataclasses and presets;
* :mod:`npr_mi.shading.lights` — point / directional / headlight;
* :mod:`npr_mi.shading.field` — :func:`shade_aovs`, the styles on AOV maps;
* sRGB encoding for 8-bit output is :mod:`npr_mi.images` (re-exported here).
"""
from .formulas import (  # noqa: F401
    GOOCH_1998, GOOCH_PAPER, GOOCH_PRESETS, STYLES, BlinnPhongParams, GoochParams,
    SpecularParams, ToonParams, as_jit, blinn_phong, gooch, half_vector, resolve_style,
    safe_dot, safe_normalize, safe_pow, specular_only, specular_term, toon, toon_level,
)
from .lights import HEADLIGHT, Light, light_from_emitter, light_from_props, light_from_scene, parse_light  # noqa: F401
from .field import analytic_sphere_aovs, shade_aovs  # noqa: F401
from ..images import encode_srgb, to_uint8  # noqa: F401
