import os

os.environ.setdefault("NPR_MI_VARIANT", "llvm_ad_rgb")
os.environ.setdefault("NPR_MI_QUIET", "1")

import npr_mi  # noqa: E402,F401  (selects the variant, registers plugins)
