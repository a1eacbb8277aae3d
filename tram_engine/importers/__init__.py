"""Readers of foreign formats (official TRAM results folders) that compose them into a result.

Above both the contract and the world stage: they read a format, compose it as the world stage
does and return the contract's Result. numpy-only, so the Blender extension imports them too.
"""
