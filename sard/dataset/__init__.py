"""Dataset tooling for aerial person detection: convert, split by group, and measure box sizes.

Pure Python (numpy + OpenCV for thumbnails); never imports torch or ultralytics.
"""

from sard.dataset.convert import FORMATS, ClassMap, ConvertResult, convert
from sard.dataset.labels import Box, read_yolo_labels, write_yolo_labels
from sard.dataset.split import SPLIT_BY, SplitResult, parse_ratios, split
from sard.dataset.stats import DatasetStats, dataset_stats

__all__ = [
    "FORMATS",
    "SPLIT_BY",
    "Box",
    "ClassMap",
    "ConvertResult",
    "DatasetStats",
    "SplitResult",
    "convert",
    "dataset_stats",
    "parse_ratios",
    "read_yolo_labels",
    "split",
    "write_yolo_labels",
]
