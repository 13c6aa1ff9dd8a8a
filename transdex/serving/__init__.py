"""`transdex serve`: the policy server (``server``), its sessions (``session``) and wire format (``wire``).

``transdex_serve_pb2*.py`` are generated from ``schemas/transdex_serve.proto`` (docs/formats/serve.md says
how to regenerate them; a test checks they match). Nothing here but ``server`` and ``session`` imports torch.
"""
