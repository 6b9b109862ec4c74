"""Self-contained HTML reports of campaigns, comparisons and studies, and CSVs of their tables.

`content` gathers a report's sections (settings with their descriptions, dataset version,
vehicle, seed, tables, figures, intervals, provenance) from the database and the result files;
`svg` draws its Plotly figures as static SVG (no plotly.js, no kaleido, no outside request);
`html` writes the page with a print stylesheet; `views` serves them under ``/api/v1``.
"""
