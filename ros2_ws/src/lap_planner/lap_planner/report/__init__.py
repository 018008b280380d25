"""What a run leaves behind: result files, plots, markdown reports and the README's tables.

Above ``core`` (it formats core's results) and below ``ros``, ``bench`` and the CLI.
"""
