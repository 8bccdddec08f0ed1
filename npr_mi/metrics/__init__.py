"""npr_mi.metrics"""
