"""Speed without changing the numerics by default: one probe of the machine (``hardware``), the thread policy
(``threads``, read before torch loads), precision (``precision``: bf16, TF32, autocast), the CPU/GPU fast path
(``fastpath``) and the one check that judges a fast path against fp32 (``fp32_check``), the CUDA allocator policy
(``allocator``) and small torch helpers (``torch_utils``)."""
