"""The METAVerse network: pillars -> U-Net -> Fourier velocity features -> (mu, sigma, nontrav)."""
from .batch import FrameBatch, concat_batches, make_batch
from .checkpoint import CheckpointError, load_checkpoint, load_shipped, save_checkpoint, shipped_path
from .config import ModelConfig, model_preset
from .loss import LossConfig, gaussian_nll, nnpu_loss
from .network import MetaVerseNet, Prediction, fourier_features, fourier_frequencies
from .pillars import PillarFeatureNet, PillarInput, pillarize

__all__ = ["FrameBatch", "concat_batches", "make_batch", "CheckpointError", "load_checkpoint", "load_shipped", "save_checkpoint", "shipped_path",
           "ModelConfig", "model_preset", "LossConfig", "gaussian_nll", "nnpu_loss", "MetaVerseNet", "Prediction",
           "fourier_features", "fourier_frequencies", "PillarFeatureNet", "PillarInput", "pillarize"]
