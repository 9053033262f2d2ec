"""Speed without changing the numerics by default: what the machine is (``hardware``), the thread policy
(``threads``, read before torch loads), the update's precision (``precision``), the CPU/GPU fast setting
(``fastpath``) and the check that it computes what fp32 computes (``fp32_check``), the C allocator policy
(``allocator``) and small torch helpers (``torch_utils``)."""
