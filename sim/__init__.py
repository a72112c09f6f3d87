"""sim — the world, JSBSim flight and guidance, sensor models and the onboard camera.

Never estimates. Imports only ``navfuse.records`` from the rest of the project.
"""
