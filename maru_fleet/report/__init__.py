"""Analysis of results: the paper's statistics, figures and a Markdown summary (`maru report`)."""
