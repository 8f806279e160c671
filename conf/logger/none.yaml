# No logger (the summary table and results.json are still written).
backend: none
