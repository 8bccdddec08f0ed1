"""npr_mi.shading"""
