"""Reference models: re-triangulation at known poses, covisibility, reconstruction."""
