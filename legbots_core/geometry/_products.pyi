"""The geometry's matrix product in C (``_products.c``); see ``transforms.mul``."""

from typing import Any

def mul(a: Any, b: Any, n: int, p: int, /) -> bytearray: ...
