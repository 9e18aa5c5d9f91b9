"""Reports that tell a whole story (``halfcar demo``).
"""
