"""Variant selection and plugin registration on import."""
import subprocess
import sys

import mitsuba as mi
import pytest

import npr_mi
from npr_mi import plugins


def test_default_variant_is_llvm_ad_rgb():
    assert mi.variant() == "llvm_ad_rgb"


def test_every_plugin_module_documents_its_parameters():
    # one plugin per file, each with Mitsuba's parameter table in its class docstring
    names = plugins.plugin_modules()
    assert {"blinn_phong", "gooch", "toon", "specular_only", "npr", "field_aov"} <= set(names)
    for name in names:
        mod = sys.modules[f"npr_mi.plugins.{name}"]
        docs = [getattr(v, "__doc__", "") or "" for v in vars(mod).values() if isinstance(v, type)]
        assert any(".. pluginparameters::" in d for d in docs), name


@pytest.mark.parametrize("name", ["blinn_phong", "gooch", "toon", "specular_only"])
def test_bsdf_plugins_load_by_name(name):
    bsdf = mi.load_dict({"type": name})
    assert isinstance(bsdf, mi.BSDF)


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



def test_no_top_level_plugins_package_is_installed(tmp_path):
    # run outside the repository so that only what is installed can be imported
    code = ("import importlib.util, npr_mi; "
            "print(importlib.util.find_spec('plugins') is None, npr_mi.plugins.__name__)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["True", "npr_mi.plugins"]
