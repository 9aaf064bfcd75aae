"""Demo faces in topologies of their own (made by tools/make_demo_meshes.py)."""
