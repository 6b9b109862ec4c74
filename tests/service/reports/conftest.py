"""Fixtures of the report tests: the campaign and study tests' app, users and inline runners."""

from __future__ import annotations

from tests.service.campaigns import conftest as campaigns
from tests.service.studies import conftest as studies

# Shared fixtures (pytest finds fixtures by module globals): the API tests' database and app,
# users of every role, and the runners executing a campaign's or a study's chunks inline.
migrated_settings = campaigns.migrated_settings
engine = campaigns.engine
app = campaigns.app
settings = campaigns.settings
client = campaigns.client
viewer = campaigns.viewer
engineer = campaigns.engineer
other_engineer = campaigns.other_engineer
admin = campaigns.admin
run_inline = campaigns.run_inline
run_study_inline = studies.run_inline
