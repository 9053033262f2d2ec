"""The tasks: the registry of pixel-observation tasks (``registry``), the Gymnasium wrappers a task is built from
(``wrappers``), headless rendering (``rendering``) and one backend per simulator (``backends``).

Users import the registry's functions from the package root (``rb.make``, ``rb.resolve``, ``rb.register``).
"""
