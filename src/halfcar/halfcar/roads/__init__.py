"""Road profiles: the height of the road surface against distance (bumps, humps, potholes,
ISO 8608 roughness, composites), and the shape families a fit can choose from.
"""
