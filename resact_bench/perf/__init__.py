"""Speed without changing the numerics by default: the thread policy (``threads``, read before torch loads), the
CPU/GPU fast path (``fastpath``), the CUDA allocator policy (``allocator``) and small torch helpers
(``torch_utils``)."""
