"""The rasterizers' fixed-point grid: vertices snap to 1/256 pixel, and triangles with a vertex beyond the
guard band are dropped (their snapped coordinates would overflow the edge functions). Shared by the tensor
rasterizer (rasterize.py), its numba twin (zbuffer.py) and the loop reference (reference.py)."""

SUBPIXEL_BITS = 8
SUBPIXEL = 1 << SUBPIXEL_BITS
HALF_SUBPIXEL = SUBPIXEL // 2
GUARD_BAND_PX = float(1 << 21)
