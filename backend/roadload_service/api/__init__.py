"""HTTP layer shared by every domain's views: problem+json errors and the request dependencies.

Views import their aliases from `roadload_service.api.deps` (``SessionDep``, ``CurrentUser``,
``require``, ``PageDep``) and raise `roadload_service.api.errors.ProblemError`.
"""
