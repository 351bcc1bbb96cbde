"""Bring your own material: tensile data, homogeneous-deformation stresses, and fitting.

* :mod:`soft_tube_gym.tensile.data`: tensile-test CSV files (uniaxial, equibiaxial, pure
  shear), validated row by row; Treloar's 1944 data ships as an example.
* :mod:`soft_tube_gym.tensile.stress`: the nominal stress of each test mode, derived from a
  strain energy ``W(I1, I2)`` of :mod:`soft_tube_gym.physics.materials`.
* :mod:`soft_tube_gym.tensile.fit`: least-squares fits of a model to the data, and
  ``W_safe`` chosen as the paper does.
"""
