"""Developer tools: ``make bench``, the hand-written reference loop, the docs generator.

Beside the layers: may import any library layer (the CLI only as a subprocess it times); nothing imports it.
"""
