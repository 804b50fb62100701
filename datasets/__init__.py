"""clutterbench.datasets"""
