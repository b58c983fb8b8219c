// normals_block_prelude.h: the opening of both gradient-normals snippets (normals_gradient_planes.h,
// normals_gradient_block.h): the float type, and this thread's block of B columns of row r.
typedef decltype(factor) S;
typedef wp::vec_t<3, S> V;
const int B = 64;
const int height = ok_d.shape[1], width = ok_d.shape[2];
const int c0 = blk * B;
const int nc = width - c0 < B ? width - c0 : B;
