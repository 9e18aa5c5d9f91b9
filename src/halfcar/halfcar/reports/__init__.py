"""Reports for a reader: the lab loop's and the diagnosis' (tables, plots, Markdown, HTML,
JSON) and the whole story of ``halfcar demo``.
"""
