"""The zero-input controller: shows the free drift, and is the cleanest physics check."""

from __future__ import annotations

from dataclasses import dataclass

from .base import Controller, register


@register
@dataclass(frozen=True)
class NoControl(Controller):
    kind = "none"
