"""Helpers shared by every layer, with no dependency on any of them (the standard library and numpy
only): the retrieval directions, the executors that run generation units and evaluation episodes,
and the statistics of every reported figure.

The layers import one way (DESIGN.md §1, checked by ``tests/test_layers.py``)::

    common -> datasets -> datagen -> models -> zoo -> eval -> cli

``models`` and ``zoo`` never import ``datagen``, so that loading a model does not load SAPIEN.
"""
