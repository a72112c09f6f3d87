"""mgs2net — the (MGS)²-Net cross-view geo-localization model, its data, training and evaluation.

Knows nothing about filters or MAVLink. Imports only ``navfuse.records`` from the rest of the project.
"""
