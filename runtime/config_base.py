"""The base of every scenario section: strict, frozen, no unknown keys, no NaN/inf; and
the field types the sections share (the runtime/config_*.py section modules use them)."""
from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

Pos = Annotated[float, Field(gt=0)]
NonNeg = Annotated[float, Field(ge=0)]
# TOML arrays are lists; strict mode would refuse them as tuples.
Pair = Annotated[list[float], Field(min_length=2, max_length=2)]
PosPair = Annotated[list[Pos], Field(min_length=2, max_length=2)]
Edge = Annotated[list[int], Field(min_length=2, max_length=2)]
# an address a socket binds or sends to: an IPv4 / IPv6 literal or a host name
Host = Annotated[str, Field(pattern=r"^[A-Za-z0-9_.:-]{1,253}$")]


class Section(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, allow_inf_nan=False)
