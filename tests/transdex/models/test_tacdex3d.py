"""The taxel graph of the 3DTacDex-P baseline against its definition, written out node by node."""

import torch

from transdex.models.tacdex3d import EdgeLayer, TaxelGraphEncoder, tiny


def test_an_edge_layer_adds_the_mlp_of_each_node_and_its_largest_neighbour_differences():
    torch.manual_seed(0)
    B, N, C, k = 2, 7, 5, 3
    layer = EdgeLayer(C)
    h = torch.randn(B, N, C)
    neighbours = torch.stack([torch.randperm(N)[:k] for _ in range(B * N)]).reshape(B, N, k)
    rows = (neighbours + N * torch.arange(B)[:, None, None]).reshape(-1)

    expected = torch.empty(B, N, C)
    for b in range(B):
        for i in range(N):
            message = torch.stack([h[b, j] - h[b, i] for j in neighbours[b, i]]).amax(dim=0)
            expected[b, i] = h[b, i] + torch.relu(layer.mlp(torch.cat([h[b, i], message])[None]))[0]
    torch.testing.assert_close(layer(h, rows), expected, rtol=0, atol=1e-6)


def test_the_tactile_feature_is_per_frame_and_ignores_the_taxels_order():
    torch.manual_seed(0)
    encoder = TaxelGraphEncoder(tiny())
    forces, positions = torch.randn(3, 40, 3), torch.rand(3, 40, 3)
    together = encoder(forces, positions)
    # Each frame's graph is its own: a frame encoded alone gives its row of the batch.
    alone = torch.cat([encoder(forces[i : i + 1], positions[i : i + 1]) for i in range(3)])
    torch.testing.assert_close(together, alone, rtol=0, atol=1e-6)
    order = torch.randperm(40)
    torch.testing.assert_close(encoder(forces[:, order], positions[:, order]), together, rtol=0, atol=1e-5)
