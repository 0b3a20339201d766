// Vite builds the UI into the folder build.rs gives it (embedded in the server binary).
import { defineConfig } from 'vite';

export default defineConfig({
  base: '/',
  build: {
    target: 'es2022',
    // three.js alone is ~600 kB minified; one chunk keeps the embedded table short.
    chunkSizeWarningLimit: 1500,
    reportCompressedSize: false,
  },
});
