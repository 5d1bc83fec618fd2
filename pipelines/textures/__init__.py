"""Texture binding for the bind_textures stage: quality checks and binders (procedural offline, HTTP service)."""

from .binders import BINDERS, Binding, HttpBinder, ProceduralBinder, TextureBinder, make_binder, part_palette
from .quality import texture_problem

__all__ = [
    "BINDERS",
    "Binding",
    "HttpBinder",
    "ProceduralBinder",
    "TextureBinder",
    "make_binder",
    "part_palette",
    "texture_problem",
]
