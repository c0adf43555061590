"""Adapters to other libraries' contracts: gymnax (``gymnax``) and JaxMARL (``jaxmarl``),
each an optional extra.
"""
