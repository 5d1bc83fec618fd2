"""TopoCap stage II: latent flow matching from video to motion on any rig (see :mod:`.model`)."""

from .model import FlowConfig, TopoCapFlow

__all__ = ["FlowConfig", "TopoCapFlow"]
