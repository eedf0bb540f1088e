"""What a user looks at: offscreen VTK renderings and the self-contained 3D viewer page."""
