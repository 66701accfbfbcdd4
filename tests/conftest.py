import pytest

from crn_hil.scenario_files import load_scenario


@pytest.fixture(scope="session")
def quick():
    """The quick profile, shortened: small enough for many tests."""
    return load_scenario("quick").with_frames(40)
