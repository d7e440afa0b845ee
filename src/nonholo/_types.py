"""Array type aliases used in annotations (jaxtyping). Shapes use a leading space for 1-D."""

from jaxtyping import Array, ArrayLike, Bool, Float, Int

Scalar = Float[Array, ""]
ScalarLike = Float[ArrayLike, ""] | float
Vector2 = Float[Array, " 2"]
Series = Float[Array, " n"]

__all__ = [
    "Array",
    "ArrayLike",
    "Bool",
    "Float",
    "Int",
    "Scalar",
    "ScalarLike",
    "Series",
    "Vector2",
]
