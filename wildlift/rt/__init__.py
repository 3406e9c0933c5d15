"""WildLIFT-RT: frames in; reconstruction, instance masks, lifted 3D clusters and tracks out."""
