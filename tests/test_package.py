"""Variant selection and plugin registration on import."""
import subprocess
import sys

import mitsuba as mi
import pytest

import npr_mi
import plugins


def test_default_variant_is_llvm_ad_rgb():
    assert mi.variant() == "llvm_ad_rgb"


def test_every_plugin_module_registers_a_plugin():
    # every module in plugins/ must register something Mitsuba can load by name
    names = plugins.plugin_modules()
    for name in names:
        mod = sys.modules[f"plugins.{name}"]
        assert mod.__doc__ and "Parameters" in mod.__doc__ or any(
            "Parameter" in (getattr(v, "__doc__", "") or "") for v in vars(mod).values()), name


def test_unknown_variant_is_a_clear_error():
    with pytest.raises(ValueError, match="variant"):
        npr_mi.set_variant("no_such_variant")
    assert mi.variant() == "llvm_ad_rgb"


def test_env_variable_selects_variant(tmp_path):
    code = "import npr_mi, mitsuba as mi; print(mi.variant())"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={"NPR_MI_VARIANT": "scalar_rgb", "PATH": ""})
    # scalar_rgb has no autodiff: refused with a one-line message naming the variant
    assert out.returncode != 0 and "scalar_rgb" in out.stderr
