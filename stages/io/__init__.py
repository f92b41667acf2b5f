"""File formats: the HDF5 artifact contract and the KITTI-360 on-disk layout."""
