"""Operators: import a result or an official TRAM folder, reconstruct from a strip, export, check engine."""

from . import check_engine, cleanup, export_formats, export_take, import_result, reconstruct, retarget

_modules = (import_result, reconstruct, export_take, check_engine, retarget, cleanup, export_formats)


def register():
    for module in _modules:
        module.register()


def unregister():
    for module in reversed(_modules):
        module.unregister()
