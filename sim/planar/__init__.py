"""The pymunk planar surrogate of the lateral rocking plane (Fig. 6a)."""
