"""Metrics of npr-mi: images (PSNR, albedo PSNR, normal and depth error, mask IoU) and lines
(precision / recall / F, cross-view flicker).  Arrays in, floats out; see each function."""
from .image import (MAX_PSNR_DB, albedo_psnr, albedo_scale, depth_rel_err, mask_iou,  # noqa: F401
                    normal_mae, psnr)
from .lines import DEFAULT_LINE_TOL, LinePRF, flicker, flicker_pairs, line_prf  # noqa: F401

__all__ = ["psnr", "albedo_scale", "albedo_psnr", "normal_mae", "depth_rel_err", "mask_iou",
           "line_prf", "LinePRF", "flicker", "flicker_pairs", "MAX_PSNR_DB", "DEFAULT_LINE_TOL"]
