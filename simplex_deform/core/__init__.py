"""The method (DESIGN.md §1): numpy and scipy only, arrays in and arrays out, no bpy."""
