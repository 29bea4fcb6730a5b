"""Statistics, claim verdicts, figures and the Markdown report of the thesis reproduction."""
