"""npr_mi.edges"""
