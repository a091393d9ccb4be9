"""Developer tools: ``make bench``, the hand-written reference loop, the docs generator.

Beside the layers: may import any of them; nothing in the library imports it.
"""
