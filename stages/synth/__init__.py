"""The synthetic town: a KITTI-360-layout dataset generated from a 3D scene and a simulated HDL-64E."""
