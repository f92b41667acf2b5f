"""Render: KITTI-360 scans and aggregated maps -> ego-centred BEV image pairs, splits and turn events."""
