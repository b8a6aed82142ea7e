//! Triangle meshes and their file formats (STL, OBJ, COLLADA).
