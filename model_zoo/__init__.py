"""PyTorch side of edgegrasp: the YOLO-GS model zoo, losses, assignment and training."""

from edgegrasp.model_zoo.complexity import count_flops, count_params
from edgegrasp.model_zoo.variants import VARIANTS, Variant, build_model, get_variant
from edgegrasp.model_zoo.yolo_gs import YoloGS, YoloGSConfig

__all__ = ["VARIANTS", "Variant", "YoloGS", "YoloGSConfig", "build_model", "count_flops", "count_params", "get_variant"]
