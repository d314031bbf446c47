"""Neural and fixed image encoders, and observers composed with them (imports p2t_torch and torch/torchvision;
never envs or train)."""

from p2t.models.encoded import EncodedObserver
from p2t.models.encoders import (
    ConvMapEncoder,
    FlattenEncoder,
    ImageEncoder,
    KeypointCNN,
    PreprocessEncoder,
    ResNet18Encoder,
    SmallCNN,
    encoder_from_spec,
)

__all__ = ["ConvMapEncoder", "EncodedObserver", "FlattenEncoder", "ImageEncoder", "KeypointCNN", "PreprocessEncoder",
           "ResNet18Encoder", "SmallCNN", "encoder_from_spec"]
