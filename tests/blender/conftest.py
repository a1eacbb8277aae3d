import pytest

bpy = pytest.importorskip("bpy", reason="PyPI bpy 5.0.1 is needed for the Blender tests (scripts/setup.sh)")


@pytest.fixture(scope="session")
def addon():
    import tram_blender

    tram_blender.register()
    yield tram_blender
    tram_blender.unregister()


@pytest.fixture
def clean_scene(addon):
    # read_homefile keeps registered classes (read_factory_settings would drop add-ons).
    bpy.ops.wm.read_homefile(use_empty=True)
    return bpy.context.scene
