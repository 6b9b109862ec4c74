"""The browser dashboard's static files (HTML, CSS, ES modules), shipped as package data.

Nothing here runs in Python: `roadload_service.frontend` finds this directory and serves it.
"""
