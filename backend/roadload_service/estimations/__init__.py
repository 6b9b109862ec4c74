"""Road estimations from uploaded measurements (METHOD.md §10), and their accepted evidence."""
