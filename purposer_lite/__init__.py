"""purposer_lite: the stages of Purposer (Ugrinovic et al.) in readable PyTorch.

Vocabulary, used in every docstring and shape comment:

    B  batch            T  frames (30 fps)        T' latent steps (T' = T / 2)
    J  joints (22)      G  codebooks              K  codes per codebook (counted per book)
    C  channels/width   N  scene points           L  transformer layers
"""
