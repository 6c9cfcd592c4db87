"""The runner's force-calibration panel: the form, its result, and bad masses refused beside the field."""

from __future__ import annotations

import re

import pytest

from tests.web.conftest import created_id, form_post, htmx


def _session(client) -> int:
    experiment_id = created_id(
        form_post(client, "/experiments/new", {"name": "Cal", "source": "preset", "preset": "rahman2011-exp1"})
    )
    assert form_post(client, "/subjects", {"code": "S01", "consent": "1"}).status_code == 303
    subject_id = re.search(r'data-subject-id="(\d+)"', client.get("/subjects").text).group(1)
    return created_id(
        form_post(client, f"/experiments/{experiment_id}/sessions", {"subject_id": subject_id, "operator": "person"})
    )


def test_the_runner_takes_a_calibration_and_shows_its_result(browser_client):
    session_id = _session(browser_client)
    page = browser_client.get(f"/sessions/{session_id}").text
    assert 'id="force-calibration" data-state="missing"' in page and 'id="calibration-form"' in page
    r = htmx(browser_client, "POST", f"/sessions/{session_id}/force-calibration", data={"reference_mass_kg": "0.5"})
    assert r.status_code == 200, r.text
    assert re.search(r'id="force-calibration" data-state="ok" data-gain="1.0"', r.text)
    assert "Gain <strong>1.000</strong>" in r.text and 'data-calibrated="true">force gain 1.00' in r.text
    listed = browser_client.get(f"/api/v1/sessions/{session_id}/force-calibrations").json()
    assert [(c["reference_mass_kg"], c["created_by"]) for c in listed] == [(0.5, "alice")]


@pytest.mark.parametrize("bad", ["-1", "0", "1e308", "heavy", ""])
def test_a_bad_mass_is_refused_naming_the_field(browser_client, bad):
    session_id = _session(browser_client)
    r = htmx(browser_client, "POST", f"/sessions/{session_id}/force-calibration", data={"reference_mass_kg": bad})
    assert r.status_code == 422, r.text
    assert "reference_mass_kg" in r.text
    assert browser_client.get(f"/api/v1/sessions/{session_id}/force-calibrations").json() == []
