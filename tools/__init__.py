"""Developer tools that are not part of the product: the extension zips never ship this folder.

Run them from the repository root (``python -m tools.NAME``); they use only ``opd_core``'s
public API.
"""
