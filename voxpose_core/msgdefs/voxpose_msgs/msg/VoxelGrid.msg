# A carved occupancy grid (the visual hull of one synchronized frame) on a regular lattice.
#
# Voxel (i, j, k) has its centre at origin + voxel_size * (i, j, k) in header.frame_id;
# i runs along x, j along y, k along z.

# stamp: the capture stamp of the frame the grid was carved from; frame_id: world.
std_msgs/Header header

# Edge length of a voxel, metres.
float64 voxel_size

# World position of the centre of voxel (0, 0, 0), metres.
geometry_msgs/Point origin

# Number of voxels along x, y and z.
uint32 size_x
uint32 size_y
uint32 size_z

# Number of occupied voxels (the number of set bits in occupancy).
uint32 occupied_count

# Occupancy, bit-packed: one bit per voxel, 1 = occupied. The size_x*size_y*size_z bits are in
# C order with x slowest and z fastest (bit index = (i * size_y + j) * size_z + k), packed
# eight to a byte most significant bit first (numpy.packbits, bitorder big); the last byte is
# padded with zero bits, so the array has ceil(size_x*size_y*size_z / 8) bytes.
uint8[] occupancy
