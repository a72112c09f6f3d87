"""(MGS)²-Net model components: each module is usable and tested on its own; ``net`` assembles them."""
