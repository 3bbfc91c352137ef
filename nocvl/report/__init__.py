"""Leaderboard tables (Markdown, LaTeX, CSV, HTML), error and recall plots, and per-run
HTML reports, all built from the files a run leaves in its folder."""
