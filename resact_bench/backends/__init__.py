"""Simulator backends: one module per simulator, each with ``EXTRA`` and ``make_env(spec)``.

``make_env`` returns the raw simulator as a Gymnasium env with ``render_mode="rgb_array"`` whose ``render()`` gives an
upright ``(image_size, image_size, 3)`` uint8 frame from ``spec.camera``; ``resact_bench.registry.make`` adds the
common wrapper stack. ``EXTRA`` names the pip extra that installs the simulator (``None`` for core ones).
"""
