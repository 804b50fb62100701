"""clutterbench.eval"""
