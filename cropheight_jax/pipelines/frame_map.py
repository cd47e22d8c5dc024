"""How a pipeline's per-frame image stages run over a batch (both methods).

``"map"``: inside a sequential loop over the batch's frames (``lax.map`` /
``lax.scan``), so one frame's planes are in cache at a time; fastest on a CPU.
``"vmap"``: one batched computation, which XLA's partitioner splits over the
devices when the batch is sharded along its frame axis (see
:mod:`cropheight_jax.engine.devices`). Results are the same bit for bit.
"""

#: the accepted values of a ``process_batch``'s ``frame_map`` (static)
FRAME_MAPS = ("map", "vmap")


def check_frame_map(frame_map: str) -> None:
    """Raises ValueError unless ``frame_map`` is one of :data:`FRAME_MAPS`."""
    if frame_map not in FRAME_MAPS:
        raise ValueError(f"frame_map must be one of {FRAME_MAPS}, got {frame_map!r}")
