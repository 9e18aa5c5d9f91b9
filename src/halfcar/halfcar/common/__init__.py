"""What every layer may use: the memory budget, the rule for outputs, BLAS threads, checked
settings (the schema of a node's parameters). No physics here.
"""
