"""Shaders, designs and scenes ship inside the package and are found through importlib.resources."""

import importlib.resources
from pathlib import Path

import pytest

import sdprt
from sdprt.resources import is_installed_copy, resource_dir, resource_path

INSTALLED = "/app/sdprt/" not in Path(sdprt.__file__).as_posix()


@pytest.mark.parametrize("kind,name", [("shaders", "radiance.comp"), ("designs", "womersley.npz"),
                                       ("scenes", "default.toml"), ("scenes", "meshes/CREDITS.md")])
def test_resources_exist(kind, name):
    assert resource_path(kind, name).is_file()


@pytest.mark.skipif(not INSTALLED, reason="running from the source tree")
def test_installed_package_carries_its_resources():
    for kind in ("shaders", "designs", "scenes"):
        assert is_installed_copy(kind)
        assert resource_dir(kind) == Path(str(importlib.resources.files("sdprt") / kind))


def test_unknown_resource_is_a_clear_error():
    with pytest.raises(FileNotFoundError, match="no scenes file named"):
        resource_path("scenes", "nope.toml")
    with pytest.raises(ValueError, match="unknown resource kind"):
        resource_dir("textures")
