"""matedit studio: paint on the rendering in a browser and see the edit, live (docs/studio.md)."""
