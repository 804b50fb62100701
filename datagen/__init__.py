"""clutterbench.datagen"""
