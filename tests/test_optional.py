"""The optional packages' helper: a missing extra is a user's error naming what to install."""

from __future__ import annotations

import pytest

from posetsearch.errors import PosetsearchError, RunFolderError
from posetsearch.optional import is_installed, optional_import


def test_a_missing_optional_package_is_an_error_that_names_the_extra_and_the_flag():
    with pytest.raises(RunFolderError) as caught:
        optional_import(
            "posetsearch_no_such_extra",
            message="recording needs it: pip install 'posetsearch[nothing]'",
            where="--video",
            error=RunFolderError,
        )
    assert caught.value.where == "--video" and "posetsearch[nothing]" in caught.value.message
    assert caught.value.exit_code == 2
    assert not is_installed("posetsearch_no_such_extra")


def test_an_installed_package_comes_back_as_its_module():
    json = optional_import("json", message="unused", where="--x")
    assert json.loads("[1]") == [1] and is_installed("json")
    with pytest.raises(PosetsearchError):  # a submodule that is not there is missing too
        optional_import("json.no_such_part", message="m", where="w")
