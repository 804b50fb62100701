"""clutterbench.zoo"""
